"""``igl-face demo`` on a fresh machine: downloads from a loopback server, no network, --offline,
a corrupted model; and the progress output's rules."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import data_path
from loopback import closed_port_url, serve

from igl_face import progress
from igl_face.cli import main
from igl_face.fitting.model_io import SAMPLE_PHOTO, clear_model_cache, sources

FACE_STEPS = "fetch,fit,face-ik,edit,swap-mouth"


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """A fresh machine: an empty cache, no IGL_FACE_DATA."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("IGL_FACE_CACHE", str(cache))
    monkeypatch.delenv("IGL_FACE_DATA", raising=False)
    clear_model_cache()
    return cache


def _lines(text: str, needle: str) -> list[str]:
    return [ln for ln in text.splitlines() if needle in ln]


def test_without_network_one_line_and_the_mesh_part(fresh, tmp_path, monkeypatch, capsys):
    url = closed_port_url()
    monkeypatch.setenv("IGL_FACE_MODEL_URL", url)
    monkeypatch.setenv("IGL_FACE_SAMPLE_URL", url)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--steps", f"samples,clean,{FACE_STEPS}", "--timeout", "5"]) == 0
    text = capsys.readouterr().out
    fetch = _lines(text, "[fetch]")
    assert len(fetch) == 2 and "downloading the Surrey Face Model" in fetch[0] and "MB" in fetch[0]
    assert "non-commercial" in fetch[0]
    assert "could not fetch the Surrey Face Model and the sample photo" in fetch[1]
    assert not _lines(text, "] skipped") and not _lines(text, "[fit]")  # said once, by the fetch step
    assert (out / "bumpy-cleaned.obj").is_file() and (out / "samples" / "bar.obj").is_file()
    assert not (out / "fit-image_0010").exists()
    assert not fresh.exists() or not any(p.is_file() for p in fresh.rglob("*"))


def test_offline_downloads_nothing(fresh, tmp_path, monkeypatch, capsys):
    root = tmp_path / "server"
    root.mkdir()
    with serve(root) as (url, requests):
        monkeypatch.setenv("IGL_FACE_MODEL_URL", url)
        monkeypatch.setenv("IGL_FACE_SAMPLE_URL", url)
        args = ["demo", "--offline", "--out", str(tmp_path / "d"), "--steps", f"samples,{FACE_STEPS}"]
        assert main(args) == 0
    assert requests == []
    fetch = _lines(capsys.readouterr().out, "[fetch]")
    assert len(fetch) == 1 and "offline: not downloading the Surrey Face Model" in fetch[0]


@pytest.fixture
def shared(tmp_path):
    """A server root holding copies of the shared model files and the sample photo."""
    sfm, faces = data_path("sfm"), data_path("faces")
    root = tmp_path / "server"
    shutil.copytree(sfm, root / "share")
    (root / "photos").mkdir()
    for name in SAMPLE_PHOTO["files"]:
        shutil.copy(faces / name, root / "photos" / name)
    return root


@pytest.mark.needs_data
def test_fresh_machine_fetches_then_does_the_whole_job(shared, fresh, tmp_path, monkeypatch, capsys):
    from igl_face.image import read_image

    out = tmp_path / "demo"
    with serve(shared) as (url, requests):
        monkeypatch.setenv("IGL_FACE_MODEL_URL", url + "/share")
        monkeypatch.setenv("IGL_FACE_SAMPLE_URL", url + "/photos")
        assert main(["demo", "--out", str(out), "--steps", FACE_STEPS]) == 0
    n_files = len(sources()["sfm"]["files"]) + len(SAMPLE_PHOTO["files"])
    assert len(requests) == n_files
    text = capsys.readouterr().out
    assert len(_lines(text, "[fetch]")) == 1 and not _lines(text, "] skipped")
    for rel in ("fit-image_0010/overlay.png", "fit-image_0010/mesh.obj", "compare-face/report.json",
                "edit-image_0010/edited.png", "swap-mouth-image_0010/swapped.png"):
        assert (out / rel).is_file(), rel
    photo = read_image(fresh / "faces" / "image_0010.png")
    edited = read_image(out / "edit-image_0010" / "edited.png")
    swapped = read_image(out / "swap-mouth-image_0010" / "swapped.png")
    assert edited.shape == photo.shape == swapped.shape
    from igl_face.fitting.landmarks import load_landmarks

    mouth = load_landmarks(fresh / "faces" / "image_0010.pts")[48:68]
    centre, width = mouth.mean(axis=0), np.ptp(mouth[:, 0])
    for img in (edited, swapped):  # both changed the photo, most strongly around the mouth
        strong = np.argwhere((np.abs(img.astype(int) - photo.astype(int)) > 40).any(axis=2))[:, ::-1]
        assert len(strong) > 100
        assert np.linalg.norm(np.median(strong, axis=0) + 0.5 - centre) < width
    face_ik = (out / "compare-face" / "report.json").read_text()
    assert '"face-ik"' in face_ik and "fitted to image_0010" in face_ik


@pytest.mark.needs_data
def test_corrupted_model_says_so(tmp_path, monkeypatch, capsys):
    sfm, faces = data_path("sfm"), data_path("faces")
    data = tmp_path / "data"
    shutil.copytree(sfm, data / "sfm")
    shutil.copytree(faces, data / "faces")
    p = data / "sfm" / "sfm_shape_3448.bin"
    b = bytearray(p.read_bytes())
    b[12:16] = np.float32(1e6).tobytes()  # the first mean coordinate: 1e6 mm
    p.chmod(0o644)
    p.write_bytes(bytes(b))
    monkeypatch.setenv("IGL_FACE_DATA", str(data))
    monkeypatch.setenv("IGL_FACE_CACHE", str(tmp_path / "cache"))
    clear_model_cache()
    assert main(["demo", "--out", str(tmp_path / "d"), "--steps", f"samples,{FACE_STEPS}"]) == 1
    cap = capsys.readouterr()
    assert _lines(cap.out, "[fit] failed:") and "sfm_shape_3448.bin: corrupted" in cap.out
    assert len(_lines(cap.out, "bin: corrupted:")) == 1 and "] skipped" not in cap.out  # said once
    assert "wrote 8 files" in cap.out  # the mesh part still ran
    assert cap.err.count("\n") == 1 and cap.err.startswith("igl-face: error: demo step(s) failed: fit")


# ---- progress output ------------------------------------------------------------------------------
def test_progress_is_off_when_stdout_is_not_a_terminal(capsys):
    assert not progress.enabled()  # pytest captures stdout: not a terminal
    assert list(progress.progress(range(3), total=3)) == [0, 1, 2]
    assert capsys.readouterr().err == ""


def test_compile_notice_once_and_only_on_a_terminal(monkeypatch, capsys):
    monkeypatch.setattr(progress, "_announced", False)
    monkeypatch.setattr(progress, "kernels_cached", lambda command: False)
    assert not progress.announce_compilation("fit")  # not a terminal
    monkeypatch.setattr(progress, "enabled", lambda quiet=False: not quiet)
    assert not progress.announce_compilation("fit", quiet=True)
    assert progress.announce_compilation("fit")
    assert not progress.announce_compilation("fit")  # once
    assert capsys.readouterr().err == f"igl-face: {progress.COMPILE_NOTICE}\n"
    monkeypatch.setattr(progress, "_announced", False)
    monkeypatch.setattr(progress, "kernels_cached", lambda command: True)
    assert not progress.announce_compilation("fit")  # nothing to compile: nothing said


def test_a_command_that_ran_to_the_end_is_not_announced_again(tmp_path, monkeypatch):
    import igl_face.kernel_cache as kc

    monkeypatch.setattr(kc, "FOLDER", str(tmp_path / "numba"))
    assert not progress.kernels_cached("deform")
    progress.mark_kernels_cached("deform")
    assert progress.kernels_cached("deform") and not progress.kernels_cached("fit")
    monkeypatch.setattr(progress, "_kernel_stamp", lambda: "a-changed-source")  # numba recompiles
    assert not progress.kernels_cached("deform")


def test_cli_marks_a_compiled_command_after_it_succeeds(tmp_path, monkeypatch):
    import igl_face.kernel_cache as kc
    from igl_face.cli import main

    monkeypatch.setattr(kc, "FOLDER", str(tmp_path / "numba"))
    mesh = Path(__file__).resolve().parents[1] / "meshes"
    args = ["deform", str(mesh / "bar.obj"), "--method", "laplacian", "--handles",
            str(mesh / "bar-handles.json"), "--quiet"]
    assert main([*args, "--out", str(tmp_path / "missing" / "x.obj")]) == 2
    assert not progress.kernels_cached("deform")  # a failed run proves nothing
    assert main([*args, "--out", str(tmp_path / "x.obj")]) == 0
    assert progress.kernels_cached("deform")


def test_every_compiled_module_is_checked_for_a_cache_entry():
    """The compile notice looks at KERNEL_MODULES: a new module of numba kernels must join it, or
    its first compilation goes unannounced."""
    from pathlib import Path

    root = Path(progress.__file__).resolve().parent
    compiled = {".".join(("igl_face", *p.relative_to(root).with_suffix("").parts))
                for p in root.rglob("*.py") if "numba.njit" in p.read_text(encoding="utf-8")}
    assert compiled and compiled == set(progress.KERNEL_MODULES)
