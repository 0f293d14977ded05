"""Conformance checks for landmark detectors (kind ``detector``).

What every detector must do, whatever its method: reject bad arrays with ``ImageError``; find no
face in photos without one (a flat colour, noise, a shaded rendering of a smooth head-like mesh),
returning an empty list; on a photo of a face, return ``Detection`` objects of consistent shapes,
deterministically, in the project's pixel convention (x to the right, y down, origin at the top-left
corner): the subject's right eye on the image's left and above the mouth, points that move with a
crop of the photo by exactly the crop's offset and mirror with a mirrored photo.

The face photo is the shared data's ``faces/image_0010.png`` (``IGL_FACE_DATA``). A check that needs
it, or a detector's runtime or model files (``Detector.unavailable``), is skipped with the reason
(``unittest.SkipTest``, which pytest honours), except under CI (``CI=true``), where it fails.
"""

from __future__ import annotations

import functools
import os
import unittest

import numpy as np

from igl_face.errors import IglFaceError
from igl_face.image.detection import SCHEMES, Detection
from igl_face.registry import registry
from igl_face.testing import check


def _skip(reason: str) -> None:
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        raise AssertionError(f"CI must run this check: {reason}")
    raise unittest.SkipTest(reason)


def _detector(kind: str, name: str):  # noqa: ANN202
    cls = registry.get(kind, name)
    why = cls.unavailable()
    if why:
        _skip(f"detector '{name}' cannot run here: {why}")
    return registry.create(kind, name)


@functools.lru_cache(maxsize=1)
def _face_photo() -> np.ndarray | None:
    from igl_face.data import data_dir
    from igl_face.image.io import read_image

    d = data_dir()
    p = d / "faces" / "image_0010.png" if d is not None else None
    return read_image(p) if p is not None and p.is_file() else None


def face_photo() -> np.ndarray:
    """``(h,w,3) uint8``: the shared face photo (skips, or fails under CI, when it is absent)."""
    img = _face_photo()
    if img is None:
        _skip("the face photo faces/image_0010.png is not under IGL_FACE_DATA")
    return img


def faceless_images() -> dict[str, np.ndarray]:
    """Photos without a face: a flat colour, uniform noise and a shaded rendering of a smooth
    head-sized ellipsoid mesh (``check_model`` of the fitting checks), 320x240 to 640x480."""
    from igl_face.image.raster import rasterize
    from igl_face.testing.fitting import check_model

    rng = np.random.default_rng(7)
    m = check_model()
    V = m.mean
    Vi = np.column_stack([320 + 2.2 * V[:, 0], 240 - 2.2 * V[:, 1], V[:, 2]])
    r = rasterize(Vi, m.faces, (640, 480))
    F = m.faces
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    shade = np.abs(n[:, 2]) / np.maximum(np.linalg.norm(n, axis=1), 1e-12)
    render = np.where(r.face_id >= 0, 40 + 200 * shade[np.maximum(r.face_id, 0)], 20).astype(np.uint8)
    return {
        "flat colour": np.full((240, 320, 3), (180, 140, 120), np.uint8),
        "noise": rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
        "mesh rendering": np.repeat(render[:, :, None], 3, axis=2),
    }


def _ibug(d: Detection) -> np.ndarray:
    return d.ibug68()


def _eye_distance(lm: np.ndarray) -> float:
    return float(np.linalg.norm(lm[36] - lm[45]))


@check("detector")
def check_detector_rejects_bad_images(kind: str, name: str) -> None:
    """Arrays that are not photos raise ImageError (a project error), never something else."""
    det = registry.create(kind, name)
    bad = {
        "a list": [[0, 1], [2, 3]],
        "a 1-D array": np.zeros(100, np.uint8),
        "two channels": np.zeros((64, 64, 2), np.uint8),
        "an empty image": np.zeros((0, 0, 3), np.uint8),
        "NaN pixels": np.full((64, 64, 3), np.nan),
        "int64 pixels": np.zeros((64, 64, 3), np.int64),
    }
    for what, img in bad.items():
        try:
            det.detect(img)  # type: ignore[arg-type]
        except IglFaceError:
            continue
        except Exception as exc:
            raise AssertionError(
                f"{what}: raised {type(exc).__name__}, not an igl-face error: {exc}") from exc
        raise AssertionError(f"{what}: accepted without an error")


@check("detector")
def check_detector_finds_no_face_in_faceless_images(kind: str, name: str) -> None:
    """A flat colour, noise and a rendered smooth mesh give an empty list, not an error."""
    det = _detector(kind, name)
    for what, img in faceless_images().items():
        found = det.detect(img)
        assert isinstance(found, list), f"{what}: detect must return a list"
        assert found == [], f"{what}: {len(found)} face(s) found in a photo without one"


@check("detector")
def check_detector_output_shapes(kind: str, name: str) -> None:
    """Detections on a face photo: consistent shapes, finite values, scores and confidences in
    [0, 1], the box around the points, largest face first."""
    det = _detector(kind, name)
    img = face_photo()
    found = det.detect(img)
    assert isinstance(found, list) and len(found) >= 1, "no face found in the face photo"
    for d in found:
        assert isinstance(d, Detection), f"got {type(d).__name__}, not a Detection"
        assert d.scheme in SCHEMES, f"unknown scheme {d.scheme!r}"
        n = SCHEMES[d.scheme].n_points
        assert d.landmarks.shape == (n, 2) and d.landmarks.dtype == np.float64, "landmarks shape/dtype"
        assert np.isfinite(d.landmarks).all(), "landmarks not finite"
        assert d.confidence.shape == (n,) and ((d.confidence >= 0) & (d.confidence <= 1)).all()
        assert d.box.shape == (4,) and d.box[0] < d.box[2] and d.box[1] < d.box[3], "box must be x0<x1, y0<y1"
        assert 0.0 <= d.score <= 1.0, f"score {d.score} not in [0, 1]"
        lm = d.ibug68()
        assert lm.shape == (68, 2) and np.isfinite(lm).all(), "ibug68() must give (68,2) finite points"
        c = d.ibug68_confidence()
        assert c.shape == (68,) and ((c >= 0) & (c <= 1)).all(), "ibug68_confidence() out of [0, 1]"
        w, h = d.box[2] - d.box[0], d.box[3] - d.box[1]
        mid = np.median(lm, axis=0)
        inside_x = d.box[0] - w / 2 < mid[0] < d.box[2] + w / 2
        inside_y = d.box[1] - h / 2 < mid[1] < d.box[3] + h / 2
        assert inside_x and inside_y, "the points are not at the box"
    areas = [d.area for d in found]
    assert areas == sorted(areas, reverse=True), "detections must come largest first"


@check("detector")
def check_detector_deterministic(kind: str, name: str) -> None:
    """The same photo gives the same detections, bit for bit; uint16 and RGBA copies of it the same."""
    det = _detector(kind, name)
    img = face_photo()
    a, b = det.detect(img), det.detect(img.copy())
    assert len(a) == len(b), "different numbers of faces"
    same = all(np.array_equal(x.landmarks, y.landmarks) for x, y in zip(a, b, strict=True))
    assert same, "different points from the same photo"
    c = det.detect(img.astype(np.uint16) * 257)
    rgba = np.concatenate([img, np.full((*img.shape[:2], 1), 255, np.uint8)], axis=2)
    e = det.detect(rgba)
    for what, other in (("uint16", c), ("RGBA", e)):
        assert len(other) == len(a), f"{what} copy: {len(other)} faces, not {len(a)}"
        assert np.allclose(other[0].landmarks, a[0].landmarks), f"{what} copy: different points"


@check("detector")
def check_detector_pixel_convention(kind: str, name: str) -> None:
    """x right, y down, origin at the top-left corner: the right eye is left of the left eye and
    above the mouth; cropping the photo's top-left moves every point by the crop's offset; a
    mirrored photo gives mirrored points (``x -> width - x``, left and right swapped)."""
    from igl_face.fitting.landmarks import MIRROR

    det = _detector(kind, name)
    img = face_photo()
    lm = _ibug(det.detect(img)[0])
    eye = _eye_distance(lm)
    assert lm[36, 0] < lm[45, 0], "ibug 37 (the right eye) must be left of ibug 46: x to the right"
    assert lm[36:48, 1].mean() < lm[48:68, 1].mean(), "the eyes must be above the mouth: y down"
    dx, dy = 37, 23
    cropped = det.detect(np.ascontiguousarray(img[dy:, dx:]))
    assert cropped, "no face found in the cropped photo"
    shift = float(np.linalg.norm((_ibug(cropped[0]) + np.array([dx, dy]) - lm).mean(axis=0)))
    assert shift < 0.02 * eye, f"cropping by ({dx}, {dy}) moved the points by {shift:.2f} px more than that"
    w = img.shape[1]
    mirrored = det.detect(np.ascontiguousarray(img[:, ::-1]))
    assert mirrored, "no face found in the mirrored photo"
    back = _ibug(mirrored[0])[MIRROR]
    back[:, 0] = w - back[:, 0]
    inner = slice(17, 68)
    err = float(np.linalg.norm(back[inner] - lm[inner], axis=1).mean())
    assert err < 0.05 * eye, f"mirrored photo: points {err:.2f} px from the mirrored originals"
    bias = float(np.abs((back[inner] - lm[inner]).mean(axis=0)[0]))
    assert bias < 0.01 * eye + 0.5, f"mirrored photo: x off by {bias:.2f} px on average (origin?)"
