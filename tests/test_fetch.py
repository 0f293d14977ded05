"""Fetching the model: a loopback HTTP server stands in for GitHub (these machines have no internet)."""

from __future__ import annotations

import functools
import http.server
import shutil
import socket
import threading

import numpy as np
import pytest
from conftest import data_path

from igl_face.cli import main
from igl_face.errors import ModelError
from igl_face.fitting.model_io import EOS_COMMIT, SOURCES, clear_model_cache, fetch_model, load_model


class _Quiet(http.server.SimpleHTTPRequestHandler):
    requests: list[str]

    def log_message(self, *args) -> None:
        pass

    def do_GET(self) -> None:
        self.requests.append(self.path)
        super().do_GET()


@pytest.fixture
def shared_sfm():
    return data_path("sfm")


@pytest.fixture
def served(tmp_path, shared_sfm):
    """``(url, folder, requests)``: an HTTP server on 127.0.0.1 serving a copy of the shared sfm files."""
    root = tmp_path / "server"
    shutil.copytree(shared_sfm, root)
    requests: list[str] = []
    handler = type("H", (_Quiet,), {"requests": requests})
    serve = functools.partial(handler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), serve)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", root, requests
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


@pytest.fixture
def empty_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("IGL_FACE_CACHE", str(cache))
    monkeypatch.delenv("IGL_FACE_DATA", raising=False)
    monkeypatch.delenv("IGL_FACE_MODEL_URL", raising=False)
    clear_model_cache()
    return cache


def _leftovers(cache):
    return sorted(p.name for p in cache.rglob("*")) if cache.exists() else []


def test_pins_match_the_shared_copies():
    import hashlib

    src = data_path("sfm")
    for name, sha in SOURCES["sfm"]["files"].items():
        assert hashlib.sha256((src / name).read_bytes()).hexdigest() == sha, name
    assert EOS_COMMIT in SOURCES["sfm"]["base_url"] and len(EOS_COMMIT) == 40


def test_fetch_then_load_from_cache(served, shared_sfm, empty_cache):
    url, _, requests = served
    with pytest.raises(ModelError, match="fetch-model sfm"):
        load_model("sfm")
    folder = fetch_model("sfm", base_url=url)
    assert folder == empty_cache / "sfm"
    assert sorted(p.name for p in folder.iterdir()) == sorted(SOURCES["sfm"]["files"])
    assert len(requests) == len(SOURCES["sfm"]["files"])
    m = load_model("sfm")
    assert m.n_vertices == 3448 and m.n_expression == 6
    ref = load_model("sfm", path=str(shared_sfm))
    np.testing.assert_array_equal(m.identity_basis, ref.identity_basis)
    fetch_model("sfm", base_url=url)  # everything verified in place: no new download
    assert len(requests) == len(SOURCES["sfm"]["files"])


def test_locally_damaged_file_is_fetched_again(served, empty_cache):
    url, _, requests = served
    folder = fetch_model("sfm", base_url=url)
    (folder / "ibug_to_sfm.txt").write_text("damaged")
    n = len(requests)
    fetch_model("sfm", base_url=url)
    assert requests[n:] == ["/ibug_to_sfm.txt"]
    assert load_model("sfm").landmark_vertices[8] == 33


def test_corrupted_file_on_server_stores_nothing(served, empty_cache):
    url, root, _ = served
    data = bytearray((root / "sfm_shape_3448.bin").read_bytes())
    data[1000] ^= 0x01
    (root / "sfm_shape_3448.bin").write_bytes(bytes(data))
    with pytest.raises(ModelError, match=r"sfm_shape_3448\.bin: SHA-256 mismatch.*nothing was stored"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_truncated_download_stores_nothing(served, empty_cache):
    url, root, _ = served
    p = root / "sfm_3448_edge_topology.json"
    p.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(ModelError, match="SHA-256 mismatch"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_missing_file_on_server(served, empty_cache):
    url, root, _ = served
    (root / "sfm_model_contours.json").unlink()
    with pytest.raises(ModelError, match=r"cannot download .*sfm_model_contours\.json: HTTP 404"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_server_down(empty_cache):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ModelError, match=r"cannot download http://127\.0\.0\.1:\d+/.*no network"):
        fetch_model("sfm", base_url=f"http://127.0.0.1:{port}", timeout=5)
    assert _leftovers(empty_cache) == []


def test_environment_url_and_cli(served, empty_cache, monkeypatch, tmp_path, capsys):
    url, _, requests = served
    monkeypatch.setenv("IGL_FACE_MODEL_URL", url + "/")
    dest = tmp_path / "models" / "sfm"
    assert main(["fetch-model", "sfm", "--dest", str(dest)]) == 0
    assert "8 files verified" in capsys.readouterr().out
    assert (dest / "sfm_shape_3448.bin").is_file() and requests
    assert load_model("sfm", path=str(dest)).n_vertices == 3448
    monkeypatch.delenv("IGL_FACE_MODEL_URL")
    assert main(["fetch-model", "sfm", "--url", url, "--dest", str(tmp_path / "again")]) == 0


def test_cli_errors(empty_cache, capsys):
    assert main(["fetch-model", "nosuch"]) == 2
    assert "no downloadable model named 'nosuch'" in capsys.readouterr().err
    assert main(["fetch-model", "bfm2017"]) == 2
    assert "not redistributable" in capsys.readouterr().err
    assert main(["fetch-model", "sfm", "--url", "notaurl"]) == 2
    assert "cannot download notaurl/" in capsys.readouterr().err


@pytest.fixture
def shared_bfm():
    return data_path("bfm")


def test_fetch_bfm_mappings_only(tmp_path, shared_bfm, empty_cache):
    """``fetch-model bfm`` fetches eos's mapping files for the Basel Face Models, never a model."""
    root = tmp_path / "bfm-server"
    shutil.copytree(shared_bfm, root)
    requests: list[str] = []
    handler = type("H", (_Quiet,), {"requests": requests})
    serve = functools.partial(handler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), serve)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        folder = fetch_model("bfm", base_url=f"http://127.0.0.1:{server.server_address[1]}")
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)
    assert sorted(p.name for p in folder.iterdir()) == sorted(SOURCES["bfm"]["files"])
    assert not any(r.endswith((".h5", ".mat")) for r in requests)
