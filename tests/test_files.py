"""Inputs and outputs: regular files under a size limit, all-or-none staged outputs, signals,
leftover temporaries, two runs into one folder, and file names that are not UTF-8."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from igl_face.cli import main
from igl_face.errors import IglFaceError, MeshError
from igl_face.files import (
    TMP_PREFIX,
    StagedOutputs,
    check_input_file,
    check_output_folder,
    is_temporary,
    load_json,
    load_toml,
    max_input_bytes,
    parse_size,
    read_input,
    remove_stale_temporaries,
)
from igl_face.mesh.samples import write_samples


# ---- inputs ----------------------------------------------------------------------------------------
def test_irregular_inputs_are_refused_without_reading(tmp_path):
    (tmp_path / "zero.obj").symlink_to("/dev/zero")
    os.mkfifo(tmp_path / "pipe.obj")
    (tmp_path / "dir.obj").mkdir()
    for name, what in (("zero.obj", "a device"), ("pipe.obj", "a FIFO"), ("dir.obj", "a folder")):
        t0 = time.perf_counter()
        with pytest.raises(MeshError, match=rf"{name}: cannot read: it is {what}"):
            read_input(tmp_path / name, MeshError)
        assert time.perf_counter() - t0 < 1.0  # no endless read, no blocking open


def test_size_limit_is_configurable(tmp_path, monkeypatch):
    p = tmp_path / "m.obj"
    p.write_bytes(b"x" * 2000)
    assert max_input_bytes() == 4 << 30
    monkeypatch.setenv("IGL_FACE_MAX_INPUT_BYTES", "1k")
    with pytest.raises(IglFaceError, match=r"2000 bytes is larger than the input limit of 1024 bytes"):
        check_input_file(p)
    monkeypatch.setenv("IGL_FACE_MAX_INPUT_BYTES", "2000")
    assert check_input_file(p) == 2000
    monkeypatch.setenv("IGL_FACE_MAX_INPUT_BYTES", "lots")
    with pytest.raises(IglFaceError, match="IGL_FACE_MAX_INPUT_BYTES: not a size"):
        check_input_file(p)
    assert parse_size("4G") == 4 << 30 and parse_size("1.5M") == 1572864 and parse_size("12") == 12


def test_info_on_a_symlink_to_dev_zero_is_one_line(tmp_path):
    (tmp_path / "zero.obj").symlink_to("/dev/zero")
    r = subprocess.run([sys.executable, "-m", "igl_face", "info", str(tmp_path / "zero.obj")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "is a device" in r.stderr


def test_deep_json_is_an_error_not_a_recursion_error():
    with pytest.raises(IglFaceError, match=r"x\.json: JSON nested too deeply"):
        load_json("[" * 100_000 + "]" * 100_000, "x.json")
    assert load_json('{"a": [1, 2]}', "x.json") == {"a": [1, 2]}


def test_json_and_toml_readers_never_raise_python_errors():
    with pytest.raises(IglFaceError, match=r"x\.json: not valid JSON: Exceeds the limit"):
        load_json('{"a": ' + "9" * 5000 + "}", "x.json")  # a ValueError from int()
    with pytest.raises(IglFaceError, match=r"x\.toml: not TOML: nested too deeply"):
        load_toml("a = " + "[" * 5000 + "]" * 5000, "x.toml")
    with pytest.raises(IglFaceError, match=r"x\.toml: not TOML"):
        load_toml(b"\xff\xfe", "x.toml")
    assert load_toml("a = [1, 2]", "x.toml") == {"a": [1, 2]}


def test_blank_and_oversized_documents_are_refused_unread(tmp_path, monkeypatch):
    blank = tmp_path / "blank.obj"
    with open(blank, "wb") as fh:
        fh.truncate(1 << 20)  # a hole: no byte of it was ever written
    with pytest.raises(MeshError, match=r"blank\.obj: its first 65536 bytes are all zero"):
        read_input(blank, MeshError)
    tail = tmp_path / "tail.obj"  # zeros after real data are the reader's business, not refused here
    tail.write_bytes(b"v 0 0 0\n" + b"\0" * (1 << 17))
    assert len(read_input(tail)) == 8 + (1 << 17)
    monkeypatch.setattr("igl_face.files.DEFAULT_MAX_DOCUMENT", 1000)
    doc = tmp_path / "h.json"
    doc.write_text(" " * 2000)
    with pytest.raises(IglFaceError, match=r"h\.json: 2000 bytes is larger than the limit for a document"):
        read_input(doc, document=True)
    assert len(read_input(doc)) == 2000  # not a document: the general limit
    monkeypatch.setenv("IGL_FACE_MAX_INPUT_BYTES", "1M")  # set explicitly: it holds for documents too
    assert len(read_input(doc, document=True)) == 2000


def test_an_output_folder_holding_an_input_is_refused(tmp_path):
    (tmp_path / "a.png").write_bytes(b"x")
    (tmp_path / "link").symlink_to(tmp_path)
    for out in (tmp_path, tmp_path / "link", tmp_path / "a.png"):
        with pytest.raises(IglFaceError, match="choose another output folder"):
            check_output_folder(out, [tmp_path / "a.png"])
    check_output_folder(tmp_path / "out", [tmp_path / "a.png", None])


# ---- staged outputs ----------------------------------------------------------------------------------
def test_staged_outputs_all_or_none(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(RuntimeError), StagedOutputs(out) as stage:
        stage.path("a.txt").write_text("a")
        raise RuntimeError("half-way")
    assert sorted(os.listdir(tmp_path)) == []  # no output folder, no temporary
    with StagedOutputs(out) as stage:
        stage.path("a.txt").write_text("a")
        stage.path("b.txt").write_text("b")
        assert not out.exists()  # nothing is visible before the end
    assert sorted(os.listdir(out)) == ["a.txt", "b.txt"] and sorted(os.listdir(tmp_path)) == ["new"]


def test_a_file_not_written_fails_the_whole_set(tmp_path):
    stage = StagedOutputs(tmp_path / "o")
    with pytest.raises(IglFaceError, match=r"b\.txt: was not written"), stage:
        stage.path("a.txt").write_text("a")
        stage.path("b.txt")
    assert os.listdir(tmp_path) == []


def test_two_runs_never_mix(tmp_path):
    out = tmp_path / "o"
    with StagedOutputs(out, owns=("view_*.txt",)) as stage:
        for k in range(3):
            stage.path(f"view_{k}.txt").write_text(f"first {k}")
    (out / "notes.txt").write_text("mine")
    with StagedOutputs(out, owns=("view_*.txt",)) as stage:
        for k in range(2):
            stage.path(f"view_{k}.txt").write_text(f"second {k}")
    assert sorted(os.listdir(out)) == ["notes.txt", "view_0.txt", "view_1.txt"]
    assert (out / "view_1.txt").read_text() == "second 1"


def test_stale_temporaries_are_removed_and_never_outputs(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"{TMP_PREFIX}{dead.pid}-x"
    stale.mkdir()
    (stale / "0-mesh.obj").write_text("half")
    mine = tmp_path / f"{TMP_PREFIX}{os.getpid()}-y"  # a live process's: kept
    mine.mkdir()
    assert is_temporary(stale) and not is_temporary(tmp_path / "mesh.obj")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert not stale.exists() and mine.exists()


SIGNAL_CHILD = textwrap.dedent("""
    import sys, time
    from igl_face.files import StagedOutputs, Terminated, install_signal_handlers
    install_signal_handlers()
    try:
        with StagedOutputs(sys.argv[1]) as stage:
            stage.path("mesh.obj").write_text("v 0 0 0")
            print("ready", flush=True)
            time.sleep(60)
    except (Terminated, KeyboardInterrupt):
        sys.exit(143)
""")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signals_remove_temporaries(tmp_path, sig):
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-c", SIGNAL_CHILD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        assert any(is_temporary(e) for e in tmp_path.iterdir())  # staged, hidden
        p.send_signal(sig)
        assert p.wait(30) == 143
    finally:
        p.kill()
    assert os.listdir(tmp_path) == []  # no output folder, no temporary


def test_cli_sigterm_exit_status_and_cleanup(tmp_path):
    """``igl-face demo`` killed by SIGTERM mid-run exits 143 and leaves no temporaries."""
    out = tmp_path / "demo"
    p = subprocess.Popen([sys.executable, "-m", "igl_face", "demo", "--out", str(out), "--offline"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().startswith("[samples]")
        p.send_signal(signal.SIGTERM)
        code = p.wait(60)
    finally:
        p.kill()
    assert code in (0, 143)  # 0 when it finished before the signal arrived
    leftovers = [q for q in [*out.rglob("*"), *tmp_path.iterdir()] if is_temporary(q)]
    assert leftovers == []


# ---- file names that are not UTF-8 -----------------------------------------------------------------
@pytest.fixture
def latin1(tmp_path):
    """A folder with a name that is not UTF-8 (Latin-1 'é'), holding the sample meshes."""
    d = Path(os.fsdecode(os.fsencode(tmp_path) + b"/caf\xe9"))
    d.mkdir()
    write_samples(d)
    return d


def test_non_utf8_names_work_in_the_mesh_commands(latin1, capsys):
    bar, h = latin1 / "bar.obj", latin1 / "bar-handles.json"
    assert main(["info", str(bar)]) == 0
    assert main(["clean", str(bar), str(latin1 / "clean.obj"), "--handles", str(h),
                 "--handles-out", str(latin1 / "h2.json")]) == 0
    assert main(["simplify", str(bar), str(latin1 / "coarse.ply"), "--ratio", "0.5"]) == 0
    assert main(["deform", str(bar), "--method", "biharmonic", "--handles", str(h),
                 "--out", str(latin1 / "d.obj"), "--info", str(latin1 / "d.json")]) == 0
    assert main(["compare", str(bar), "--handles", str(h), "--out", str(latin1 / "cmp"),
                 "--methods", "biharmonic,laplacian"]) == 0
    capsys.readouterr()
    for name in ("clean.obj", "h2.json", "coarse.ply", "d.obj", "d.json", "cmp/report.png", "cmp/report.md"):
        assert (latin1 / name).is_file(), name
    assert "caf\\xe9" in (latin1 / "cmp" / "report.md").read_text()  # shown, escaped, in the report


def test_non_utf8_name_in_an_error_is_one_line(latin1, capsys):
    assert main(["info", str(latin1 / "missing.obj")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "caf\\xe9" in err


def test_non_utf8_names_work_for_photos(latin1, capsys):
    from conftest import data_path

    faces = data_path("faces")
    import shutil

    for n in ("image_0010.png", "image_0010.pts"):
        shutil.copy(faces / n, latin1 / n)
    img, pts = str(latin1 / "image_0010.png"), str(latin1 / "image_0010.pts")
    assert main(["fit", "--image", img, "--landmarks", pts, "--out", str(latin1 / "fit")]) == 0
    assert (latin1 / "fit" / "overlay.png").is_file()
    assert main(["edit", "--image", img, "--landmarks", pts, "--drag", "672,360:680,360",
                 "--out", str(latin1 / "e.png"), "--preview", str(latin1 / "p.png")]) == 0
    capsys.readouterr()
    assert (latin1 / "e.png").is_file() and (latin1 / "p.png").is_file()
    np.testing.assert_equal((latin1 / "fit" / "fit.json").read_text().count("caf\\\\xe9") >= 1, True)


def test_a_killed_runs_temporary_beside_an_output_is_removed(tmp_path):
    from igl_face.files import write_text

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    left = tmp_path / f"{TMP_PREFIX}{dead.pid}-mesh.obj.abcd.obj"  # what atomic_path leaves on SIGKILL
    left.write_text("half a mesh")
    write_text(tmp_path / "mesh.obj", "v 0 0 0\n")
    assert sorted(os.listdir(tmp_path)) == ["mesh.obj"]


def test_many_writes_into_one_folder_sweep_it_once(tmp_path, monkeypatch):
    import igl_face.files as files

    swept: list[str] = []
    real = files.remove_stale_temporaries
    monkeypatch.setattr(files, "remove_stale_temporaries", lambda d: swept.append(str(d)) or real(d))
    for i in range(50):
        files.write_text(tmp_path / f"{i}.txt", str(i))
    (tmp_path / "sub").mkdir()
    files.write_text(tmp_path / "sub" / "a.txt", "a")
    assert swept == [str(tmp_path), str(tmp_path / "sub")]  # each folder once, not once per file
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"{i}.txt" for i in range(50)] + ["sub"])
