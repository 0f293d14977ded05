"""``igl-face fit-batch`` / ``batch-report``: files in, one Parquet row per input out, on Dask.

The runs use a small synthetic model saved as ``.npz`` (no shared data needed) and two local
worker processes; the distributed test starts its own ``dask scheduler`` and ``dask worker``
processes on free 127.0.0.1 ports and stops them.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

import igl_face
from igl_face.batch.headers import image_size_from_header
from igl_face.batch.output import read_results
from igl_face.cli import main
from igl_face.errors import ImageError
from igl_face.fitting.landmarks import save_landmarks
from igl_face.mesh.io import read as read_mesh_file
from igl_face.testing.fitting import check_model, synthetic_faces

N_MANIFEST = 2000


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("model") / "check.npz"
    from igl_face.registry import registry

    registry.get("model", "npz").save(check_model(), p)
    return p


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    """2,000 faces: a CSV manifest (width/height for most rows, an image for some) with a missing
    landmark file, a wrong point count, an unreadable image and a face too degenerate to fit."""
    d = tmp_path_factory.mktemp("manifest")
    L, _, _, _ = synthetic_faces(check_model(), N_MANIFEST, seed=21)
    (d / "lm").mkdir()
    cv2.imwrite(os.fspath(d / "photo.png"), np.zeros((480, 640), np.uint8))
    (d / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    rows = []
    for i in range(N_MANIFEST):
        p = d / "lm" / f"{i:05d}.pts"
        rows.append({"id": f"face{i:05d}", "landmarks": f"lm/{p.name}", "image": "", "width": 640,
                     "height": 480})
        if i == 7:
            continue  # missing file
        if i == 11:
            p.write_text("version: 1\nn_points: 60\n{\n" + "1 2\n" * 60 + "}\n")
            continue
        lm = L[i].copy()
        if i == 13:
            lm[:] = np.nan  # nothing to fit
        save_landmarks(p, lm)
    for i in (3, 19):
        rows[i].update(image="photo.png", width="", height="")
    rows[5].update(image="broken.png", width="", height="")
    with open(d / "faces.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return d / "faces.csv", L


def _run(*args) -> int:
    return main([str(a) for a in args])


def _check_complete(out: Path, n: int) -> dict:
    t = read_results(out)
    ids = t["id"].to_pylist()
    assert len(ids) == n and len(set(ids)) == n, f"{len(ids)} rows, {len(set(ids))} distinct, for {n} inputs"
    return dict(zip(ids, t.to_pylist(), strict=True))


def test_image_headers(tmp_path):
    for ext in (".png", ".jpg", ".ppm", ".pgm", ".bmp"):
        img = np.zeros((37, 53, 3) if ext != ".pgm" else (37, 53), np.uint8)
        p = tmp_path / f"a{ext}"
        cv2.imwrite(os.fspath(p), img)
        assert image_size_from_header(p) == (53, 37), ext
    (tmp_path / "t.jpg").write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF")
    for name in ("t.jpg", "missing.png"):
        with pytest.raises(ImageError, match=name):
            image_size_from_header(tmp_path / name)


def test_fit_batch_folder_and_report(tmp_path, model_file, capsys):
    """A folder of landmark files with photos of three formats beside them; the table equals the
    in-process fit_batch, the report lists the faces."""
    model = check_model()
    L, _, _, _ = synthetic_faces(model, 24, seed=4)
    sizes = {".png": (640, 480), ".jpg": (600, 500), ".ppm": (700, 520)}
    S = []
    for i in range(24):
        ext = list(sizes)[i % 3]
        sub = tmp_path / "in" / f"subject{i % 4}"
        sub.mkdir(parents=True, exist_ok=True)
        save_landmarks(sub / f"img{i:02d}.pts", L[i])
        w, h = sizes[ext]
        cv2.imwrite(os.fspath(sub / f"img{i:02d}{ext}"), np.zeros((h, w, 3), np.uint8))
        S.append((w, h))
    out = tmp_path / "res"
    assert _run("fit-batch", tmp_path / "in", "--out", out, "--model", model_file, "--chunk", 5,
                "--workers", 2, "--meshes", tmp_path / "meshes") == 0
    rows = _check_complete(out, 24)
    want = igl_face.fit_batch(L, np.array(S), model=model)
    for i in range(24):
        r = rows[f"subject{i % 4}/img{i:02d}"]
        assert (r["width"], r["height"]) == S[i]
        assert r["status"] == want.status[i]
        np.testing.assert_allclose(r["identity"], want.identity[i], rtol=1e-5, atol=1e-5)  # float32 column
        cam = r["camera_scaled_orthographic"]
        np.testing.assert_allclose(cam["quaternion"], want.quaternion[i], atol=1e-7)
        V, _ = read_mesh_file(r["mesh_file"])
        assert np.abs(V - want.vertices(i)).max() < 1e-5  # mm; other blocks round differently
    assert json.loads(rows["subject0/img00"]["stages"])["refine"]["name"] == "gauss-newton"
    rep = tmp_path / "report"
    assert _run("batch-report", out, "--out", rep, "--worst", 3) == 0
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["rows"] == 24 and sum(summary["status"].values()) == 24
    assert (rep / "residuals.png").stat().st_size > 1000
    assert len(list((rep / "overlays").glob("*.png"))) == 3
    with open(rep / "worst.csv") as fh:
        rms = [float(w["rms_residual_px"]) for w in csv.DictReader(fh)]
    assert rms == sorted(rms, reverse=True)
    assert rms[0] == pytest.approx(np.nanmax(want.rms_residual_px), rel=1e-6)


def test_fit_batch_group_by_subject(tmp_path, model_file):
    """Each subject's photos fitted jointly: one row per photo, the subject's identity shared and
    equal to fit_multi's; a photo that cannot be used leaves its subject's others fitted."""
    model = check_model()
    L, S, _, _ = synthetic_faces(model, 9, seed=8)
    L[4] = np.nan  # subject 1's second photo: nothing to fit
    for i in range(9):
        sub = tmp_path / "in" / f"person{i // 3}"
        sub.mkdir(parents=True, exist_ok=True)
        save_landmarks(sub / f"photo{i}.pts", L[i])
        cv2.imwrite(os.fspath(sub / f"photo{i}.png"), np.zeros((480, 640), np.uint8))
    out = tmp_path / "res"
    assert _run("fit-batch", tmp_path / "in", "--out", out, "--model", model_file, "--group-by", "subject",
                "--chunk", 2, "--workers", 1) == 0
    rows = _check_complete(out, 9)
    assert rows["person1/photo4"]["status"] == "invalid"
    for s in range(3):
        views = [i for i in range(3 * s, 3 * s + 3) if i != 4]
        want = igl_face.fit_multi([L[i] for i in views], [tuple(int(v) for v in S[i]) for i in views],
                                  model=model)
        for i in views:
            r = rows[f"person{s}/photo{i}"]
            assert r["subject"] == f"person{s}" and r["status"] in ("ok", "not-converged")
            np.testing.assert_allclose(r["identity"], want.identity, rtol=1e-5, atol=1e-6)


def test_fit_batch_manifest_with_broken_files(tmp_path, manifest, model_file):
    """2,000 rows with broken files: one row per input, the errors as statuses, exit 0."""
    path, L = manifest
    out = tmp_path / "res"
    assert _run("fit-batch", path, "--out", out, "--model", model_file, "--chunk", 400, "--workers", 2) == 0
    rows = _check_complete(out, N_MANIFEST)
    bad = {7: ("read-error", "not found"), 11: ("read-error", "60 points"),
           5: ("read-error", "broken.png"), 13: ("invalid", "usable landmarks")}
    for i, (status, text) in bad.items():
        r = rows[f"face{i:05d}"]
        assert r["status"] == status and text in r["message"], (i, r["status"], r["message"])
        assert r["identity"] is None and r["camera_scaled_orthographic"] is None
    ok = [r for r in rows.values() if r["status"] in ("ok", "not-converged")]
    assert len(ok) == N_MANIFEST - len(bad)
    assert (rows["face00003"]["width"], rows["face00003"]["height"]) == (640, 480)  # from the PNG header
    # the rows equal the API on the same landmarks
    i = np.arange(20, 60)
    want = igl_face.fit_batch(L[i], np.tile([640, 480], (i.size, 1)), model=check_model())
    got = np.array([rows[f"face{j:05d}"]["identity"] for j in i])
    np.testing.assert_allclose(got, want.identity, rtol=1e-5, atol=1e-5)
    # a rerun of the finished command changes nothing; other options are refused
    before = {f.name: f.stat().st_mtime_ns for f in out.glob("part-*.parquet")}
    assert _run("fit-batch", path, "--out", out, "--model", model_file, "--chunk", 400, "--workers", 1) == 0
    assert before == {f.name: f.stat().st_mtime_ns for f in out.glob("part-*.parquet")}
    assert _run("fit-batch", path, "--out", out, "--model", model_file, "--chunk", 400,
                "--tolerance", 0.05) == 2  # other parameters: refused, nothing rewritten
    assert before == {f.name: f.stat().st_mtime_ns for f in out.glob("part-*.parquet")}


@pytest.mark.parametrize("case", ["missing-column", "garbage-parquet", "no-input", "changed-options"])
def test_bad_manifest_is_one_line_exit_2(tmp_path, case, model_file, capsys, manifest):
    out = tmp_path / "res"
    args = ["--model", model_file, "--workers", 1]
    if case == "missing-column":
        p = tmp_path / "m.csv"
        p.write_text("id,image\na,x.png\n")
    elif case == "garbage-parquet":
        p = tmp_path / "m.parquet"
        p.write_bytes(b"PAR1 this is not parquet")
    elif case == "no-input":
        p = tmp_path / "nothing.csv"
    else:
        p = manifest[0]
        out.mkdir()
        (out / "_run.json").write_text(json.dumps({"format": "igl-face-batch/1", "chunk": 7}))
    assert _run("fit-batch", p, "--out", out, *args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("igl-face: error:"), err
    assert not list(out.glob("part-*")) if out.exists() else True


def _start(args, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(args, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, **kw)


def _stop(p: subprocess.Popen) -> None:
    """Kill ``p`` and every process of its session (its workers)."""
    if p is None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)


def _wait_parts(out: Path, n: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    t0 = time.time()
    while len(list(out.glob("part-*.parquet"))) < n:
        if proc.poll() is not None:
            raise AssertionError(f"finished early: {proc.stdout.read().decode()[-2000:]}")
        if time.time() - t0 > timeout:
            raise AssertionError("no progress")
        time.sleep(0.05)


def test_resume_after_kill_9(tmp_path, manifest, model_file):
    """``kill -9`` of the driver after some chunks; the same command then completes the table
    with exactly one row per input, keeping the chunks already written."""
    path, _ = manifest
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "igl_face", "fit-batch", os.fspath(path), "--out", os.fspath(out),
           "--model", os.fspath(model_file), "--chunk", "100", "--workers", "1"]
    p = _start(cmd)
    try:
        _wait_parts(out, 3, p)
        os.kill(p.pid, signal.SIGKILL)  # the driver only: its workers go down with it below
    finally:
        _stop(p)
    kept = {f.name: f.stat().st_mtime_ns for f in out.glob("part-*.parquet")}
    assert 3 <= len(kept) < 20
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "chunks from a previous run" in r.stdout
    _check_complete(out, N_MANIFEST)
    assert all(os.stat(out / k).st_mtime_ns == v for k, v in kept.items()), "finished chunks were refitted"
    assert not [f for f in out.iterdir() if f.name.startswith(".")], "temporary files left behind"
    run = json.loads((out / "_run.json").read_text())
    assert run["complete"] is True and "model_licence" in run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_distributed_run_survives_a_dead_worker(tmp_path, manifest, model_file):
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1: the table equals the
    local run's, and killing a worker mid-run still gives every row."""
    path, _ = manifest
    dask = Path(sys.executable).with_name("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(_start([os.fspath(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                             "--no-dashboard", "--no-show"]))
        for _ in range(2):
            procs.append(_start([os.fspath(dask), "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                 "--nworkers", "1", "--no-dashboard", "--death-timeout", "60"]))
        local = tmp_path / "local"
        assert _run("fit-batch", path, "--out", local, "--model", model_file, "--chunk", 250,
                    "--workers", 2) == 0
        out = tmp_path / "dist"
        cmd = [sys.executable, "-m", "igl_face", "fit-batch", os.fspath(path), "--out", os.fspath(out),
               "--model", os.fspath(model_file), "--chunk", "50", "--scheduler", address, "--ship-landmarks"]
        run = _start(cmd)
        procs.append(run)
        _wait_parts(out, 2, run)
        _stop(procs[1])  # one worker (and its nanny) dies mid-run
        assert run.poll() is None and len(list(out.glob("part-*.parquet"))) < N_MANIFEST // 50
        assert run.wait(timeout=300) == 0, run.stdout.read().decode()[-3000:]
        got = _check_complete(out, N_MANIFEST)
        want = _check_complete(local, N_MANIFEST)
        for k, w in want.items():
            g = got[k]
            assert g["status"] == w["status"] and g["message"] == w["message"], k
            if w["identity"] is not None:
                np.testing.assert_allclose(g["identity"], w["identity"], rtol=1e-5, atol=1e-6)
        assert pq.read_schema(next(out.glob("part-*.parquet"))).names == read_results(local).schema.names
    finally:
        for p in procs:
            _stop(p)
