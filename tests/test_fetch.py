"""Fetching files: a loopback HTTP server stands in for GitHub (these machines have no internet).

The download mechanics are tested on files made here (random bytes whose SHA-256 the test pins in
place of the model's), so they need no shared data; two tests check the real pins and the loaded
model against the shared copies, and skip without them.
"""

from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pytest
from conftest import data_path
from loopback import closed_port_url, serve

from igl_face.cli import main
from igl_face.errors import ModelError
from igl_face.fitting import model_io
from igl_face.fitting.model_io import (
    EOS_COMMIT,
    SAMPLE_PHOTO,
    check_pinned_file,
    clear_model_cache,
    fetch_model,
    fetch_sample_photo,
    load_model,
    sources,
)

FILES = {"a.bin": 40_000, "b.txt": 300, "c.json": 1}


@pytest.fixture
def fake_source(tmp_path, monkeypatch):
    """A model source 'sfm' of three generated files, pinned by their SHA-256; the server root."""
    rng = np.random.default_rng(0)
    root = tmp_path / "server"
    root.mkdir()
    files, sizes = {}, {}
    for name, n in FILES.items():
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        (root / name).write_bytes(data)
        files[name], sizes[name] = hashlib.sha256(data).hexdigest(), n
    spec = {**sources()["sfm"], "files": files, "sizes": sizes}
    real = model_io.sources
    monkeypatch.setattr(model_io, "sources", lambda: {**real(), "sfm": spec})
    return root


@pytest.fixture
def served(fake_source):
    with serve(fake_source) as (url, requests):
        yield url, fake_source, requests


@pytest.fixture
def empty_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("IGL_FACE_CACHE", str(cache))
    monkeypatch.delenv("IGL_FACE_DATA", raising=False)
    monkeypatch.delenv("IGL_FACE_MODEL_URL", raising=False)
    monkeypatch.delenv("IGL_FACE_SAMPLE_URL", raising=False)
    clear_model_cache()
    return cache


def _leftovers(cache):
    return sorted(p.name for p in cache.rglob("*")) if cache.exists() else []


def test_fetch_stores_verified_files(served, empty_cache):
    url, root, requests = served
    folder = fetch_model("sfm", base_url=url)
    assert folder == empty_cache / "sfm"
    assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)
    for name in FILES:
        assert (folder / name).read_bytes() == (root / name).read_bytes()
    assert sorted(requests) == sorted(f"/{n}" for n in FILES)
    fetch_model("sfm", base_url=url)  # everything verified in place: no new download
    assert len(requests) == len(FILES)


def test_locally_damaged_file_is_fetched_again(served, empty_cache):
    url, root, requests = served
    folder = fetch_model("sfm", base_url=url)
    (folder / "b.txt").write_text("damaged")
    n = len(requests)
    fetch_model("sfm", base_url=url)
    assert requests[n:] == ["/b.txt"]
    assert (folder / "b.txt").read_bytes() == (root / "b.txt").read_bytes()


def test_corrupted_file_on_server_stores_nothing(served, empty_cache):
    url, root, _ = served
    data = bytearray((root / "a.bin").read_bytes())
    data[1000] ^= 0x01
    (root / "a.bin").write_bytes(bytes(data))
    with pytest.raises(ModelError, match=r"a\.bin: SHA-256 mismatch.*nothing was stored"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_truncated_download_stores_nothing(served, empty_cache):
    url, root, _ = served
    p = root / "a.bin"
    p.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(ModelError, match="SHA-256 mismatch"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_endless_download_is_cut_off(served, empty_cache):
    url, root, _ = served
    (root / "b.txt").write_bytes(b"x" * 5000)  # far more than the pinned 300 bytes
    with pytest.raises(ModelError, match=r"sends more than 1200 bytes for a 300-byte file"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_missing_file_on_server(served, empty_cache):
    url, root, _ = served
    (root / "c.json").unlink()
    with pytest.raises(ModelError, match=r"cannot download .*c\.json: HTTP 404"):
        fetch_model("sfm", base_url=url)
    assert _leftovers(empty_cache) == []


def test_server_down(fake_source, empty_cache):
    with pytest.raises(ModelError, match=r"cannot download http://127\.0\.0\.1:\d+/.*no network"):
        fetch_model("sfm", base_url=closed_port_url(), timeout=5)
    assert _leftovers(empty_cache) == []


def test_environment_url_and_cli(served, empty_cache, monkeypatch, tmp_path, capsys):
    url, _, requests = served
    monkeypatch.setenv("IGL_FACE_MODEL_URL", url + "/")
    dest = tmp_path / "models" / "sfm"
    assert main(["fetch-model", "sfm", "--dest", str(dest)]) == 0
    out = capsys.readouterr().out
    assert f"{len(FILES)} files verified" in out and "non-commercial" in out
    assert (dest / "a.bin").is_file() and requests
    monkeypatch.delenv("IGL_FACE_MODEL_URL")
    assert main(["fetch-model", "sfm", "--url", url, "--dest", str(tmp_path / "again")]) == 0


def test_cli_errors(empty_cache, capsys):
    assert main(["fetch-model", "nosuch"]) == 2
    assert "no downloadable model named 'nosuch'" in capsys.readouterr().err
    assert main(["fetch-model", "bfm2017"]) == 2
    assert "not redistributable" in capsys.readouterr().err
    assert main(["fetch-model", "sfm", "--url", "notaurl"]) == 2
    err = capsys.readouterr().err
    assert "cannot download notaurl/" in err and err.count("\n") == 1


def test_sample_photo_is_fetched_like_a_model(tmp_path, empty_cache, monkeypatch):
    root = tmp_path / "photos"
    root.mkdir()
    files = {"image_0010.png": b"\x89PNG fake", "image_0010.pts": b"version: 1\n"}
    for n, b in files.items():
        (root / n).write_bytes(b)
    monkeypatch.setitem(SAMPLE_PHOTO, "files", {n: hashlib.sha256(b).hexdigest() for n, b in files.items()})
    monkeypatch.setitem(SAMPLE_PHOTO, "sizes", {n: len(b) for n, b in files.items()})
    with serve(root) as (url, requests):
        folder = fetch_sample_photo(base_url=url)
    assert folder == empty_cache / "faces" and sorted(requests) == ["/image_0010.png", "/image_0010.pts"]
    from igl_face.data import find

    assert find("faces/image_0010.pts") == folder / "image_0010.pts"


def test_pinned_file_check(tmp_path, fake_source):
    p = tmp_path / "a.bin"
    shutil.copy(fake_source / "a.bin", p)
    check_pinned_file(p)  # the pinned bytes
    data = bytearray(p.read_bytes())
    data[100:104] = np.float32(1e6).tobytes()  # one value overwritten in place
    p.write_bytes(bytes(data))
    with pytest.raises(ModelError, match=r"a\.bin: corrupted: it has the name and size of the pinned sfm"):
        check_pinned_file(p)
    p.write_bytes(bytes(data) + b"more")  # another size: not the pinned file, not checked
    check_pinned_file(p)
    (tmp_path / "other.bin").write_bytes(bytes(data))  # another name: not checked
    check_pinned_file(tmp_path / "other.bin")


# ---- against the shared copies (skip without them) -------------------------------------------------
def test_pins_match_the_shared_copies():
    src = data_path("sfm")
    for name, sha in sources()["sfm"]["files"].items():
        data = (src / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == sha, name
        assert len(data) == sources()["sfm"]["sizes"][name], name
    faces = data_path("faces")
    for name, sha in SAMPLE_PHOTO["files"].items():
        data = (faces / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == sha and len(data) == SAMPLE_PHOTO["sizes"][name]
    assert EOS_COMMIT in sources()["sfm"]["base_url"] and EOS_COMMIT in SAMPLE_PHOTO["base_url"]
    assert len(EOS_COMMIT) == 40


@pytest.fixture
def shared_sfm():
    return data_path("sfm")


def test_fetched_model_loads_from_the_cache(shared_sfm, tmp_path, empty_cache):
    shared = shared_sfm
    root = tmp_path / "server"
    shutil.copytree(shared, root)
    with pytest.raises(ModelError, match="fetch-model sfm"):
        load_model("sfm")
    with serve(root) as (url, _):
        fetch_model("sfm", base_url=url)
    m = load_model("sfm")
    assert m.n_vertices == 3448 and m.n_expression == 6
    ref = load_model("sfm", path=str(shared))
    np.testing.assert_array_equal(m.identity_basis, ref.identity_basis)


@pytest.fixture
def shared_bfm():
    return data_path("bfm")


def test_fetch_bfm_mappings_only(tmp_path, shared_bfm, empty_cache):
    """``fetch-model bfm`` fetches eos's mapping files for the Basel Face Models, never a model."""
    root = tmp_path / "bfm-server"
    shutil.copytree(shared_bfm, root)
    with serve(root) as (url, requests):
        folder = fetch_model("bfm", base_url=url)
    assert sorted(p.name for p in folder.iterdir()) == sorted(sources()["bfm"]["files"])
    assert not any(r.endswith((".h5", ".mat")) for r in requests)
