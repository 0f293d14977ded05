"""The mediapipe detector end to end on the shared photos, and ``igl-face detect`` / ``fit`` without
landmarks. Needs the LiteRT runtime (``pip install "igl-face[detect]"``) and the shared data: skipped
with the reason without them, except under CI (``CI=true``), where that is a failure.

The accuracy bounds here guard against regressions at the levels measured (``benchmarks/detect.py``
prints the numbers), with a margin; they are not the issue's goals, which the detector does not
meet on every photo (see the benchmark)."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
from conftest import _under_ci, data_path

import igl_face as ig
from igl_face.cli import main
from igl_face.errors import LandmarkError, ModelError, PluginError
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import image_size, read_image, write_image
from igl_face.image.detection import (
    DETECTOR_MODEL_FILES,
    detect_faces,
    detect_landmarks,
    image_for_detection,
)
from igl_face.registry import registry

pytestmark = pytest.mark.needs_data
PHOTOS = ("image_0010.png", "einstein.jpg", "takeo.ppm")


@pytest.fixture(scope="module")
def available():
    why = registry.get("detector", "mediapipe").unavailable()
    if why:
        if _under_ci():
            pytest.fail(f"CI must run the detector: {why}")
        pytest.skip(why)


def _photo(name):
    img = read_image(data_path(f"faces/{name}"))
    ann = load_landmarks(data_path(f"faces/{name.rsplit('.', 1)[0]}.pts"))
    return img, ann


def _err(lm, ann):
    return np.linalg.norm(lm - ann, axis=1) / np.linalg.norm(ann[36] - ann[45])


def test_shared_model_files_match_their_pins():
    d = data_path("detector")
    for name, sha in DETECTOR_MODEL_FILES.items():
        assert hashlib.sha256((d / name).read_bytes()).hexdigest() == sha, name
    readme = data_path("README.md").read_text()
    assert all(sha in readme for sha in DETECTOR_MODEL_FILES.values())


@pytest.mark.parametrize("name", PHOTOS)
def test_detects_the_face_of_each_shared_photo(available, name):
    img, ann = _photo(name)
    faces = detect_faces(img)
    assert len(faces) == 1
    e = _err(faces[0].ibug68(), ann)
    assert e.mean() < 0.085 and e[17:].mean() < 0.08, (e.mean(), e[17:].mean())
    assert e[36:48].mean() < 0.085 and e[48:68].mean() < 0.075
    box = faces[0].box
    assert (box[:2] <= ann.min(0) + 0.2 * np.ptp(ann, axis=0)).all()
    assert (box[2:] >= ann.max(0) - 0.2 * np.ptp(ann, axis=0)).all()


@pytest.mark.parametrize("name", PHOTOS)
def test_fit_from_detected_landmarks_near_the_annotated_fit(available, name):
    img, ann = _photo(name)
    lm, conf, _ = detect_landmarks(img)
    size = image_size(img)
    ea = np.nanmean(_err(ig.fit(ann, size).projected, ann))
    ed = np.nanmean(_err(ig.fit(lm, size, weights=conf, loss="huber").projected, ann))
    assert ed < 2.1 * ea, (ea, ed)


def test_confidence_weights_and_huber_help_on_average(available):
    """Over the shared photos, the fit with the detector's confidences and the Huber loss is nearer
    the annotations than a plain least-squares fit of the same detected points."""
    weighted, plain = [], []
    for name in PHOTOS:
        img, ann = _photo(name)
        lm, conf, _ = detect_landmarks(img)
        size = image_size(img)
        weighted.append(np.nanmean(_err(ig.fit(lm, size, weights=conf, loss="huber").projected, ann)))
        plain.append(np.nanmean(_err(ig.fit(lm, size).projected, ann)))
    assert np.mean(weighted) < np.mean(plain), (weighted, plain)


def test_model_loaded_once_per_process(available):
    from igl_face_plugins import detect_mediapipe as mp

    img, _ = _photo("takeo.ppm")
    mp.MediaPipe().detect(img)
    before = mp._interpreter.cache_info()
    mp.MediaPipe(min_score=0.6).detect(img)
    after = mp._interpreter.cache_info()
    assert after.misses == before.misses and after.hits > before.hits


def test_corrupted_or_missing_model_file(available, tmp_path):
    from igl_face_plugins import detect_mediapipe as mp

    src = data_path("detector")
    for f in DETECTOR_MODEL_FILES:
        shutil.copy(src / f, tmp_path / f)
    data = bytearray((tmp_path / "face_landmark.tflite").read_bytes())
    data[5000] ^= 0xFF
    (tmp_path / "face_landmark.tflite").write_bytes(bytes(data))
    img, _ = _photo("takeo.ppm")
    with pytest.raises(ModelError, match=r"face_landmark\.tflite: SHA-256 mismatch.*fetch-model detector"):
        mp.MediaPipe(model_dir=str(tmp_path)).detect(img)
    (tmp_path / "face_detection_short_range.tflite").unlink()
    with pytest.raises(ModelError, match="model file is missing; run igl-face fetch-model detector"):
        mp.MediaPipe(model_dir=str(tmp_path)).detect(img)


def test_missing_runtime_says_what_to_install(monkeypatch, tmp_path, capsys):
    import sys

    from igl_face_plugins import detect_mediapipe as mp

    monkeypatch.setitem(sys.modules, "ai_edge_litert", None)
    monkeypatch.setitem(sys.modules, "ai_edge_litert.interpreter", None)
    assert 'pip install "igl-face[detect]"' in mp.MediaPipe.unavailable()
    with pytest.raises(PluginError, match=r'pip install "igl-face\[detect\]"'):
        mp._litert()
    mp._interpreter.cache_clear()
    img = data_path("faces/takeo.ppm")
    assert main(["detect", str(img), "--out", str(tmp_path / "x.pts")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("igl-face: error:") and "igl-face[detect]" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.pts").exists()
    mp._interpreter.cache_clear()


# ---- the command line ------------------------------------------------------------------------
def test_cli_detect_outputs(available, tmp_path, capsys):
    img = data_path("faces/image_0010.png")
    _, ann = _photo("image_0010.png")
    assert main(["detect", str(img)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("version: 1\nn_points: 68\n{")
    pts = tmp_path / "a.pts"
    assert main(["detect", str(img), "--out", str(pts), "--preview", str(tmp_path / "p.png")]) == 0
    lm = load_landmarks(pts)
    assert _err(lm, ann).mean() < 0.085
    prev = read_image(tmp_path / "p.png")
    assert prev.shape[:2] == read_image(img).shape[:2]
    js = tmp_path / "a.json"
    assert main(["detect", str(img), "--out", str(js), "--all-faces"]) == 0
    doc = json.loads(js.read_text())
    assert doc["detector"] == "mediapipe" and len(doc["faces"]) == 1
    f = doc["faces"][0]
    np.testing.assert_allclose(np.array(f["landmarks"]), lm, atol=1e-5)
    assert len(f["confidence"]) == 68 and len(f["native"]["landmarks"]) == 468
    assert main(["detect", str(img), "--out", str(tmp_path / "many.pts"), "--all-faces"]) == 0
    assert (tmp_path / "many_0.pts").is_file()


def test_cli_detect_refusals(available, tmp_path, capsys):
    img = data_path("faces/takeo.ppm")
    existing = tmp_path / "takeo.pts"
    existing.write_text("keep me")
    assert main(["detect", str(img), "--out", str(existing)]) == 2
    assert "exists" in capsys.readouterr().err and existing.read_text() == "keep me"
    assert main(["detect", str(img), "--out", str(existing), "--force"]) == 0
    assert load_landmarks(existing).shape == (68, 2)
    flat = tmp_path / "flat.png"
    write_image(flat, np.full((200, 300, 3), 120, np.uint8))
    capsys.readouterr()
    assert main(["detect", str(flat), "--out", str(tmp_path / "none.pts")]) == 1
    assert "no face found" in capsys.readouterr().err and not (tmp_path / "none.pts").exists()
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    assert main(["detect", str(bad)]) == 2
    assert "not a readable image" in capsys.readouterr().err
    assert main(["detect", str(img), "--out", str(tmp_path / "x.txt")]) == 2
    assert main(["detect", str(img), "--face", "3", "--out", str(tmp_path / "y.pts")]) == 2
    assert "1 face(s) found" in capsys.readouterr().err
    assert main(["detect", str(img), "--detector", "nope"]) == 2
    assert "no detector plugin named 'nope'" in capsys.readouterr().err
    assert main(["detect", str(img), "--param", "crop_passes=20"]) == 2
    assert "crop_passes=20: out of range" in capsys.readouterr().err
    assert main(["detect", str(img), "--param", "models=full", "--out", str(tmp_path / "full.pts")]) == 0


def test_cli_fit_without_landmarks(available, tmp_path, capsys):
    data_path("sfm/sfm_shape_3448.bin")
    img = data_path("faces/image_0010.png")
    out = tmp_path / "fit"
    assert main(["fit", "--image", str(img), "--out", str(out)]) == 0
    doc = json.loads((out / "fit.json").read_text())
    assert doc["landmarks_detector"] == "mediapipe" and doc["landmarks_path"] is None
    assert len(doc["landmark_weights"]) == 68
    # the overlay marks detected points (the "detected" style), not as given ones
    from igl_face.image.overlay import POINT_STYLES

    given = tmp_path / "given"
    assert main(["fit", "--image", str(img), "--landmarks", str(data_path("faces/image_0010.pts")),
                 "--out", str(given)]) == 0

    def count(picture, colour):
        return int((np.abs(picture.astype(int) - colour).max(axis=2) <= 3).sum())

    det_pic, given_pic = read_image(out / "overlay.png"), read_image(given / "overlay.png")
    sky, blue = POINT_STYLES["detected"].color, POINT_STYLES["given"].color
    # (68 marks of a few exact-colour pixels each, partly covered by the fit's own marks)
    assert count(det_pic, sky) > 50 and count(given_pic, blue) > 50
    assert count(det_pic, blue) < 0.1 * count(given_pic, blue)
    assert count(given_pic, sky) < 0.1 * count(det_pic, sky)
    multi = tmp_path / "multi"
    assert main(["fit-multi", "--image", str(img), "--image", str(data_path("faces/takeo.ppm")),
                 "--out", str(multi)]) == 0
    assert (multi / "overlay_1.png").is_file()
    capsys.readouterr()
    assert main(["fit-multi", "--image", str(img), "--image", str(img), "--landmarks",
                 str(data_path("faces/image_0010.pts")), "--out", str(tmp_path / "m2")]) == 2
    assert "give one of each per photo, or none" in capsys.readouterr().err
    assert main(["fit", "--image", str(img), "--landmarks", str(data_path("faces/image_0010.pts")),
                 "--face", "1", "--out", str(tmp_path / "f")]) == 2


def _two_faces():
    import cv2

    from igl_face.image.detection import image_for_detection

    a = image_for_detection(_photo("image_0010.png")[0])
    b = image_for_detection(_photo("takeo.ppm")[0])
    canvas = np.zeros((512, 1000, 3), np.uint8)
    canvas[:, :640] = cv2.resize(a, (640, 512), interpolation=cv2.INTER_AREA)
    canvas[31:481, 680:980] = cv2.resize(b, (300, 450))
    return canvas


def test_two_faces_largest_first_and_face_k(available, tmp_path, capsys):
    canvas = _two_faces()
    faces = detect_faces(canvas)
    assert len(faces) == 2 and faces[0].area > faces[1].area
    assert faces[0].box[0] > 640 and faces[1].box[2] < 640  # takeo (the larger here), then image_0010
    lm1, _, d1 = detect_landmarks(canvas, face=1)
    np.testing.assert_array_equal(lm1, faces[1].ibug68())
    np.testing.assert_array_equal(d1.box, faces[1].box)
    with pytest.raises(LandmarkError, match="face 2 asked for, but 2 face"):
        detect_landmarks(canvas, face=2)
    img = tmp_path / "two.png"
    write_image(img, canvas)
    assert main(["detect", str(img), "--out", str(tmp_path / "f.pts"), "--all-faces"]) == 0
    assert (tmp_path / "f_0.pts").is_file() and (tmp_path / "f_1.pts").is_file()
    np.testing.assert_allclose(load_landmarks(tmp_path / "f_1.pts"), lm1, atol=1e-5)
    assert main(["fit", "--image", str(img), "--face", "1", "--out", str(tmp_path / "fit")]) == 0
    doc = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert np.allclose(np.array(doc["landmarks"], float), lm1, atol=1e-6)


@pytest.mark.parametrize("angle", [30, 90])
def test_turned_photo_gives_turned_landmarks(available, angle):
    """The crop follows the eye keypoints: a photo turned in its plane gives the same points turned
    (OpenCV's rotation, in its pixel-centre coordinates, converted to the corner convention)."""
    import cv2

    from igl_face.image.detection import image_for_detection

    img = image_for_detection(_photo("image_0010.png")[0])
    h, w = img.shape[:2]
    base = detect_faces(img)[0].ibug68()
    M = cv2.getRotationMatrix2D((w / 2 - 0.5, h / 2 - 0.5), angle, 1.0)
    turned = detect_faces(cv2.warpAffine(img, M, (w, h)))
    assert len(turned) == 1
    want = (base - 0.5) @ M[:, :2].T + M[:, 2] + 0.5
    eye = np.linalg.norm(base[36] - base[45])
    assert np.linalg.norm(turned[0].ibug68() - want, axis=1).mean() < 0.03 * eye


def test_readme_detection_block_runs(available, tmp_path):
    """The README's detection example runs as written, from a folder that is not the checkout."""
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    data_path("sfm/sfm_shape_3448.bin")
    text = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "detect_faces" in b]
    assert len(blocks) == 1
    code = blocks[0] + "\nprint(len(faces), round(float(result.rms_residual_px), 2))\n"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600, env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-3000:]
    n, rms = r.stdout.split()
    assert n == "1" and 0 < float(rms) < 10


@pytest.mark.parametrize("name", PHOTOS)
def test_mirrored_crop_agrees_with_the_direct_one(available, name):
    """FaceMesh on the mirrored crop, mirrored back and renumbered by FACEMESH_MIRROR, lands on the
    direct prediction (a wrong pairing or mirror axis moves the points by a good part of an eye)."""
    from igl_face_plugins import detect_mediapipe as mp

    img, ann = _photo(name)
    det = mp.MediaPipe(flip=False)
    rgb = image_for_detection(img)
    d = det.detect(rgb)[0]
    A = mp._crop_from_points(d.landmarks)
    direct, _ = det.face_mesh(rgb, A)
    both, _ = det.face_mesh(rgb, A, flip=True)
    eye = float(np.linalg.norm(ann[36] - ann[45]))
    # the average moves each point by half the direct-mirrored disagreement
    half = np.linalg.norm(both[:, :2] - direct[:, :2], axis=1) / eye
    # (measured: medians 0.012-0.029 of the eye-corner distance; without the renumbering 0.24-0.32)
    assert np.median(half) < 0.05 and half.max() < 0.15, (np.median(half), half.max())


@pytest.mark.parametrize("name", PHOTOS)
def test_refined_crop_holds_the_face(available, name):
    """The crop taken from the landmarks (the refinement passes) contains every annotated point
    with a margin, and is not much larger than the face."""
    from igl_face_plugins import detect_mediapipe as mp

    img, ann = _photo(name)
    d = detect_faces(img)[0]
    A = mp._crop_from_points(d.landmarks)
    M = np.vstack([A, [0.0, 0.0, 1.0]])
    uv = np.column_stack([ann, np.ones(68)]) @ np.linalg.inv(M)[:2].T / mp.MESH_INPUT
    assert (uv > 0.1).all() and (uv < 0.9).all(), (uv.min(0), uv.max(0))
    assert (np.ptp(uv, axis=0) > 0.4).any()


@pytest.mark.parametrize("name", PHOTOS)
def test_a_shift_of_a_few_pixels_moves_the_landmarks_with_it(available, name):
    """The photo moved by 1-2 pixels gives the same landmarks, moved (the crop passes run until the
    crop settles and the face presence is judged on the last one: einstein.jpg moved 2 pixels to
    the right scored 0.37 on its first crop, and settling took up to six passes)."""
    img, ann = _photo(name)
    rgb = image_for_detection(img)
    eye = float(np.linalg.norm(ann[36] - ann[45]))
    base = detect_faces(rgb)[0].ibug68()
    for dy, dx in ((0, 2), (1, 0), (2, 2)):
        moved = np.pad(rgb, ((dy, 0), (dx, 0), (0, 0)), mode="edge")
        found = detect_faces(moved)
        assert len(found) == 1, (dy, dx)
        d = np.linalg.norm(found[0].ibug68() - [dx, dy] - base, axis=1) / eye
        assert d.mean() < 0.05, (dy, dx, d.mean())
