"""Detected landmarks through every command that fits a photo: ``edit`` and ``swap-mouth`` fit them
as ``fit`` does (the detector's confidences as weights, the Huber loss), the overlays mark them,
and ``fit-batch`` detects the photos of a folder or manifest that have no landmark file, on its
workers. Also the perspective camera's columns in ``fit-batch``'s table.

The detection tests need the LiteRT runtime (``pip install "igl-face[detect]"``) and the shared
photos (copied into a temporary folder: the shared data is never written); they are skipped with
the reason without them, except under CI (``CI=true``), where that is a failure.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import _under_ci, data_path

import igl_face as ig
from igl_face.batch.output import read_results
from igl_face.batch.schema import camera_from_struct
from igl_face.cli import main
from igl_face.fitting.landmarks import load_landmarks, save_landmarks
from igl_face.image import image_size, read_image
from igl_face.image.detection import Detector, detect_landmarks
from igl_face.registry import registry
from igl_face.testing.fitting import check_model, synthetic_faces


@pytest.fixture(scope="module")
def available():
    data_path("faces/einstein.jpg")
    why = registry.get("detector", "mediapipe").unavailable()
    if why:
        if _under_ci():
            pytest.fail(f"CI must run the detector: {why}")
        pytest.skip(why)


def _run(*args) -> int:
    return main([str(a) for a in args])


class _Calls:
    """Records the ``weights`` and ``loss`` of every ``igl_face.fit`` call (and still fits)."""

    def __init__(self, monkeypatch):
        import igl_face.fitting.api as api

        self.calls: list[dict] = []
        real = api.fit

        def fit(landmarks, *args, **kw):
            self.calls.append({"landmarks": np.array(landmarks, np.float64), "weights": kw.get("weights"),
                               "loss": kw.get("loss", "squared")})
            return real(landmarks, *args, **kw)

        monkeypatch.setattr(api, "fit", fit)


def _detected(name):
    img = read_image(data_path(f"faces/{name}"))
    lm, conf, _ = detect_landmarks(img)
    return img, lm, conf


def test_edit_fits_detected_landmarks_as_fit_does(available, tmp_path, monkeypatch):
    _, lm, conf = _detected("einstein.jpg")
    x, y = lm[30]
    drag = f"{x:.1f},{y:.1f}:{x + 4:.1f},{y:.1f}"
    photo = data_path("faces/einstein.jpg")
    calls = _Calls(monkeypatch)
    assert _run("edit", "--image", photo, "--drag", drag, "--out", tmp_path / "a.png") == 0
    (c,) = calls.calls
    np.testing.assert_allclose(c["landmarks"], lm)
    np.testing.assert_allclose(c["weights"], conf)
    assert c["loss"] == "huber"
    calls.calls.clear()
    assert _run("edit", "--image", photo, "--drag", drag, "--out", tmp_path / "b.png", "--loss", "tukey") == 0
    assert calls.calls[0]["loss"] == "tukey" and calls.calls[0]["weights"] is not None
    calls.calls.clear()
    pts = data_path("faces/einstein.pts")
    assert _run("edit", "--image", photo, "--landmarks", pts, "--drag", drag,
                "--out", tmp_path / "c.png") == 0
    (c,) = calls.calls
    assert c["weights"] is None and c["loss"] == "squared"
    np.testing.assert_allclose(c["landmarks"], load_landmarks(pts))


def test_swap_mouth_fits_each_photo_by_where_its_landmarks_came_from(available, tmp_path, monkeypatch):
    _, lm_s, conf_s = _detected("image_0010.png")
    calls = _Calls(monkeypatch)
    out = tmp_path / "swap.png"
    assert _run("swap-mouth", "--source", data_path("faces/image_0010.png"),
                "--target", data_path("faces/takeo.ppm"), "--target-landmarks", data_path("faces/takeo.pts"),
                "--out", out) == 0
    src, tgt = calls.calls
    np.testing.assert_allclose(src["landmarks"], lm_s)
    np.testing.assert_allclose(src["weights"], conf_s)
    assert src["loss"] == "huber"
    assert tgt["weights"] is None and tgt["loss"] == "squared"
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["source_landmarks"] == "detected (mediapipe)"
    assert info["target_landmarks"].endswith("takeo.pts")


def test_fit_compare_overlays_mark_detected_points(available, tmp_path, monkeypatch):
    import igl_face.image.overlay as overlay

    seen = []
    real = overlay.draw_fit
    def draw_fit(*a, **k):
        seen.append(k.get("detected"))
        return real(*a, **k)

    monkeypatch.setattr(overlay, "draw_fit", draw_fit)
    calls = _Calls(monkeypatch)
    assert _run("fit-compare", "--image", data_path("faces/takeo.ppm"), "--vary", "refine=gauss-newton,none",
                "--repeats", "1", "--out", tmp_path / "cmp") == 0
    assert seen == [True, True]
    assert all(c["weights"] is not None and c["loss"] == "huber" for c in calls.calls)


# ---- fit-batch on photos ------------------------------------------------------------------------
@pytest.fixture()
def photo_folder(available, tmp_path):
    """A copy of the shared photos: image_0010 with its annotations beside it, einstein and (in a
    subfolder) takeo without; a flat grey picture (no face) and a file that is not an image."""
    src = data_path("faces")
    d = tmp_path / "photos"
    (d / "sub").mkdir(parents=True)
    shutil.copy(src / "image_0010.png", d)
    shutil.copy(src / "image_0010.pts", d)
    shutil.copy(src / "einstein.jpg", d)
    shutil.copy(src / "takeo.ppm", d / "sub")
    cv2.imwrite(str(d / "flat.png"), np.full((240, 320, 3), 128, np.uint8))
    (d / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot an image")
    cv2.imwrite(str(d / "tiny.png"), np.zeros((4, 4, 3), np.uint8))  # decodes, too small to detect in
    return d


def _rows(out: Path, n: int) -> dict:
    t = read_results(out).to_pylist()
    assert len(t) == n and len({r["id"] for r in t}) == n
    return {r["id"]: r for r in t}


def test_fit_batch_detects_photos_without_landmark_files(photo_folder, tmp_path):
    out = tmp_path / "res"
    assert _run("fit-batch", photo_folder, "--out", out, "--chunk", 2, "--workers", 1) == 0
    rows = _rows(out, 6)
    assert {k: r["status"] for k, r in rows.items()} == {
        "image_0010": "ok", "einstein": "ok", "sub/takeo": "ok", "flat": "no-face", "broken": "read-error",
        "tiny": "read-error"}
    assert "no face detected" in rows["flat"]["message"] and "broken.png" in rows["broken"]["message"]
    assert "too small" in rows["tiny"]["message"]
    given = rows["image_0010"]
    assert not given["landmarks_detected"] and given["landmark_weights"] is None
    assert given["landmarks_file"].endswith("image_0010.pts")
    ann = load_landmarks(photo_folder / "image_0010.pts")
    img = read_image(photo_folder / "image_0010.png")
    want = ig.fit(ann, image_size(img))
    np.testing.assert_allclose(given["identity"], want.identity, rtol=1e-4, atol=1e-4)
    for rid, name in (("einstein", "einstein.jpg"), ("sub/takeo", "sub/takeo.ppm")):
        r = rows[rid]
        img = read_image(photo_folder / name)
        lm, conf, _ = detect_landmarks(img)
        assert r["landmarks_detected"] and r["landmarks_file"] is None
        assert (r["width"], r["height"]) == image_size(img)
        np.testing.assert_allclose(np.array(r["landmarks"]).reshape(68, 2), lm, atol=1e-3)
        np.testing.assert_allclose(r["landmark_weights"], conf, atol=1e-6)
        want = ig.fit(lm, image_size(img), weights=conf, loss="huber")  # as `igl-face fit IMG` fits it
        np.testing.assert_allclose(r["identity"], want.identity, rtol=1e-4, atol=1e-4)
        assert r["rms_residual_px"] == pytest.approx(want.rms_residual_px, rel=1e-4)
    run = json.loads((out / "_run.json").read_text())
    assert run["config"]["detector"] == "mediapipe" and run["complete"]

    # resume: a lost part is fitted again, the others kept; exactly one row per input
    parts = sorted(out.glob("part-*.parquet"))
    assert len(parts) == 3  # 6 rows, chunks of 2
    kept = parts[0].stat().st_mtime_ns
    parts[1].unlink()
    assert _run("fit-batch", photo_folder, "--out", out, "--chunk", 2, "--workers", 1) == 0
    again = _rows(out, 6)
    assert parts[0].stat().st_mtime_ns == kept
    for k, r in rows.items():
        assert again[k]["status"] == r["status"]
        assert again[k]["identity"] == r["identity"]


def test_fit_batch_by_subject_weights_the_detected_photos(photo_folder, tmp_path):
    """A subject of a given and a detected photo: one joint fit, the detected one weighted by its
    confidences, with the Huber loss (as fit-multi fits them)."""
    out = tmp_path / "res"
    assert _run("fit-batch", photo_folder, "--out", out, "--group-by", "subject", "--workers", 1) == 0
    rows = _rows(out, 6)
    ann = load_landmarks(photo_folder / "image_0010.pts")
    a = read_image(photo_folder / "image_0010.png")
    b = read_image(photo_folder / "einstein.jpg")
    lm, conf, _ = detect_landmarks(b)
    want = ig.fit_multi([ann, lm], [image_size(a), image_size(b)], weights_list=[None, conf], loss="huber")
    for rid in ("image_0010", "einstein"):
        assert rows[rid]["status"] in ("ok", "not-converged") and rows[rid]["subject"] == "."
        np.testing.assert_allclose(rows[rid]["identity"], want.identity, rtol=1e-4, atol=1e-4)
    assert rows["einstein"]["landmarks_detected"] and rows["flat"]["status"] == "no-face"


class _OtherDetector(Detector):
    name = "other-test-detector"

    def detect(self, image):
        return []


def test_fit_batch_resume_with_another_detector_is_refused(photo_folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "res"
    (photo_folder / "sub" / "takeo.ppm").unlink()
    for f in ("image_0010.png", "image_0010.pts", "flat.png", "broken.png", "tiny.png"):
        (photo_folder / f).unlink()
    assert _run("fit-batch", photo_folder, "--out", out, "--workers", 1) == 0
    _rows(out, 1)
    registry.register(_OtherDetector, "detector", _OtherDetector.name)
    try:
        capsys.readouterr()
        assert _run("fit-batch", photo_folder, "--out", out, "--workers", 1,
                    "--detector", _OtherDetector.name) == 2
    finally:
        registry.unregister("detector", _OtherDetector.name)
    err = capsys.readouterr().err.strip()
    assert err.startswith("igl-face: error:") and "config" in err and len(err.splitlines()) == 1
    assert _run("fit-batch", photo_folder, "--out", out, "--workers", 1, "--detector", "nope") == 2


def test_fit_batch_ship_landmarks_and_manifest_rows_to_detect(photo_folder, tmp_path, capsys):
    assert _run("fit-batch", photo_folder, "--out", tmp_path / "shipped", "--ship-landmarks") == 2
    err = capsys.readouterr().err
    assert "--ship-landmarks" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "shipped").exists()
    man = photo_folder / "faces.csv"
    with open(man, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "landmarks", "image"])
        w.writerow(["given", "image_0010.pts", "image_0010.png"])
        w.writerow(["found", "", "einstein.jpg"])
    assert _run("fit-batch", man, "--out", tmp_path / "m", "--workers", 1) == 0
    rows = _rows(tmp_path / "m", 2)
    assert rows["given"]["status"] == rows["found"]["status"] == "ok"
    assert rows["found"]["landmarks_detected"] and not rows["given"]["landmarks_detected"]
    assert _run("fit-batch", man, "--out", tmp_path / "ms", "--workers", 1, "--ship-landmarks") == 0
    rows = _rows(tmp_path / "ms", 2)
    assert rows["given"]["status"] == "ok" and rows["found"]["status"] == "read-error"
    assert "--ship-landmarks" in rows["found"]["message"]


def test_fit_batch_without_the_detector_runtime_is_one_line(tmp_path, capsys, monkeypatch):
    """Photos to detect but no runtime: refused before any work, naming what to install."""
    d = tmp_path / "in"
    d.mkdir()
    cv2.imwrite(str(d / "a.png"), np.full((64, 80, 3), 90, np.uint8))
    cls = registry.get("detector", "mediapipe")
    monkeypatch.setattr(cls, "unavailable", classmethod(lambda c: "the LiteRT runtime is missing: "
                                                        'pip install "igl-face[detect]"'))
    mp = tmp_path / "m.npz"
    registry.get("model", "npz").save(check_model(), mp)
    assert _run("fit-batch", d, "--out", tmp_path / "res", "--workers", 1, "--model", mp) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "igl-face[detect]" in err and "--detector mediapipe" in err
    assert not (tmp_path / "res").exists()


def test_detector_made_once_per_worker_process(photo_folder):
    """Chunks on one worker process share the detector and its models (loaded once)."""
    from igl_face_plugins import detect_mediapipe as mp

    from igl_face.batch.inputs import COLUMNS
    from igl_face.batch.job import ChunkTask, JobConfig, fit_chunk
    from igl_face.image import detection

    def task(i, name):
        rows = {c: [None] for c in COLUMNS}
        rows["id"], rows["image"] = [name], [str(photo_folder / name)]
        return ChunkTask(i, rows, JobConfig())

    assert fit_chunk(task(0, "einstein.jpg"))["status"].to_pylist() == ["ok"]
    det = detection.create_detector("mediapipe")
    misses = mp._interpreter.cache_info().misses
    assert fit_chunk(task(1, "sub/takeo.ppm"))["status"].to_pylist() == ["ok"]
    assert mp._interpreter.cache_info().misses == misses
    assert detection.create_detector("mediapipe") is det


# ---- the perspective camera's columns ------------------------------------------------------------
def test_perspective_rows_read_back_to_fits_camera(tmp_path):
    """``camera_perspective`` holds the pinhole camera: read back, it is the camera ``fit`` (or, by
    subject, ``fit_multi``) gives the same face, and projects the model as it does."""
    model = check_model()
    mp = tmp_path / "m.npz"
    registry.get("model", "npz").save(model, mp)
    L, S, _, _ = synthetic_faces(model, 6, seed=3, image_size=(800, 600))
    with open(tmp_path / "faces.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "landmarks", "width", "height", "subject"])
        for i in range(6):
            save_landmarks(tmp_path / f"{i}.pts", L[i])
            w.writerow([f"f{i}", f"{i}.pts", *S[i], f"s{i // 3}"])
    P = model.shape(np.zeros(model.n_identity))[::50]
    for group in (False, True):
        out = tmp_path / f"res{int(group)}"
        assert _run("fit-batch", tmp_path / "faces.csv", "--out", out, "--model", mp,
                    "--camera", "perspective", "--workers", 1, "--chunk", 3,
                    *(["--group-by", "subject"] if group else [])) == 0
        rows = _rows(out, 6)
        for i in range(6):
            r = rows[f"f{i}"]
            size = tuple(int(v) for v in S[i])
            if group:
                idx = [3 * (i // 3) + k for k in range(3)]
                want = ig.fit_multi([L[k] for k in idx], [tuple(int(v) for v in S[k]) for k in idx],
                                    model=model, camera="perspective").views[i % 3].camera
            else:
                want = ig.fit(L[i], size, model=model, camera="perspective").camera
            c = camera_from_struct(r["camera_perspective"])
            assert r["camera_perspective"]["focal_estimated"] is True
            assert c.focal == pytest.approx(want.focal, rel=1e-5)
            np.testing.assert_allclose(c.principal, want.principal)
            np.testing.assert_allclose(c.rotation, want.rotation, atol=1e-6)
            np.testing.assert_allclose(c.offset, want.offset, rtol=1e-5, atol=1e-3)
            np.testing.assert_allclose(c.project(P), want.project(P), atol=1e-3)
            assert r["camera_perspective"]["scale"] == pytest.approx(want.scale, rel=1e-5)
    # the README's table documents every column and camera field
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
    table = read_results(tmp_path / "res0")
    fields = [f.name for f in table.schema.field("camera_perspective").type]
    missing = [c for c in [*table.column_names, *fields] if f"`{c}`" not in readme]
    assert not missing, f"README's Parquet schema lacks {missing}"
