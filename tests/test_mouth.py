"""Mouth substitution on the shared photos: exact outside, source-like inside, modes kept, errors clear."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import data_path

import igl_face
from igl_face.apps.mouth import mouth_cap, mouth_region, region_faces, swap_mouth
from igl_face.errors import IglFaceError, LandmarkError
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import read_image
from igl_face.image.raster import rasterize

FILES = {"image_0010": "image_0010.png", "einstein": "einstein.jpg", "takeo": "takeo.ppm"}


@pytest.fixture(scope="module")
def photos():
    out = {}
    data_path("sfm")
    model = igl_face.load_model("sfm")
    for name, f in FILES.items():
        img = read_image(data_path(f"faces/{f}"))
        lm = load_landmarks(data_path(f"faces/{name}.pts"))
        fit = igl_face.fit(lm, image_size=(img.shape[1], img.shape[0]), model=model)
        out[name] = (img, lm, fit)
    return out


def _swap(photos, source, target, **kw):
    s_img, s_lm, s_fit = photos[source]
    t_img, t_lm, t_fit = photos[target]
    return swap_mouth(s_img, s_lm, t_img, t_lm, source_fit=s_fit, target_fit=t_fit, **kw)


def _grey(a):
    return a.astype(np.float32) if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float32)


def _grad(a):
    return np.dstack([cv2.Sobel(a, cv2.CV_32F, 1, 0), cv2.Sobel(a, cv2.CV_32F, 0, 1)])


def _ncc(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def _abs(a, b):
    d = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return d if d.ndim == 1 else d.reshape(len(d), -1).mean(axis=1)


def test_region_is_defined_on_the_model_around_the_mouth(photos):
    model = photos["takeo"][2].model
    reg = mouth_region(model)
    lm = model.landmark_vertices[48:68]
    lm = lm[lm >= 0]
    assert np.isin(lm, reg.seed).all() and np.isin(lm, reg.vertices).all()
    assert np.all(reg.weights[reg.seed] == 1.0)
    outside = np.setdiff1d(np.arange(model.n_vertices), reg.vertices)
    assert np.all(reg.weights[outside] == 0.0)
    # the region is local: a small part of the face, all of it near the mouth
    assert 0 < reg.faces.size < 0.2 * len(model.faces)
    V = model.mean
    centre = V[lm].mean(axis=0)
    width = np.linalg.norm(V[model.landmark_vertices[48]] - V[model.landmark_vertices[54]])
    assert np.linalg.norm(V[reg.vertices] - centre, axis=1).max() < 1.5 * width
    assert reg.loop.size >= 3  # the SFM's mouth is a hole, closed by the cap
    Vc, Fc = mouth_cap(V, model.faces, reg)
    assert len(Fc) == len(model.faces) + reg.loop.size and len(Vc) == len(V) + 1
    assert mouth_region(model) is reg


@pytest.mark.parametrize("source,target", [("image_0010", "einstein"), ("einstein", "image_0010"),
                                           ("takeo", "image_0010")])
@pytest.mark.parametrize("carry", [True, False])
def test_swap_changes_only_the_mouth_towards_the_source(photos, source, target, carry):
    t_img = photos[target][0]
    res = _swap(photos, source, target, carry_expression=carry)
    assert res.image.shape == t_img.shape and res.image.dtype == t_img.dtype
    m = res.mask
    assert m.sum() > 200
    np.testing.assert_array_equal(res.image[~m], t_img[~m])
    # inside: different from the target, and closer to the source's texture than the target was.
    # Poisson blending keeps the source's gradients and takes the overall colour from the seam, so
    # texture is compared by image gradients and by zero-mean correlation.
    assert _abs(res.image[m], t_img[m]).mean() > 5.0
    inner = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out, tgt, src = (_grey(a) for a in (res.image, t_img, res.transferred))
    g_out, g_tgt, g_src = (_grad(a)[inner] for a in (out, tgt, src))
    assert np.abs(g_out - g_src).mean() < 0.6 * np.abs(g_tgt - g_src).mean()
    assert _ncc(out[inner], src[inner]) > _ncc(tgt[inner], src[inner]) + 0.1
    # every replaced pixel is on a region face of the target geometry used
    model = photos[target][2].model
    reg = mouth_region(model)
    Vc, Fc = mouth_cap(res.target_vertices, model.faces, reg)
    ras = rasterize(photos[target][2].camera.to_image(Vc), Fc, (t_img.shape[1], t_img.shape[0]))
    assert np.isin(ras.face_id[m], region_faces(reg, len(model.faces))).all()
    assert res.info["pixels"] == int(m.sum())
    x0, y0, x1, y1 = res.info["bbox"]
    ys, xs = np.nonzero(m)
    assert (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)


def test_carried_expression_moves_only_the_region(photos):
    res = _swap(photos, "einstein", "image_0010", carry_expression=True)
    fit = photos["image_0010"][2]
    moved = np.linalg.norm(res.target_vertices - fit.vertices, axis=1) > 1e-9
    reg = mouth_region(fit.model)
    assert moved.any() and np.isin(np.flatnonzero(moved), reg.vertices).all()


def test_without_blending_the_mask_holds_the_source_texture(photos):
    res = _swap(photos, "einstein", "image_0010", blend="none")
    np.testing.assert_array_equal(res.image[res.mask], res.transferred[res.mask])


def test_modes_are_kept(photos):
    s_img, s_lm, s_fit = photos["einstein"]
    t_img, t_lm, t_fit = photos["image_0010"]
    rng = np.random.default_rng(1)
    alpha = rng.integers(0, 256, t_img.shape[:2], dtype=np.uint8)
    rgba = np.dstack([t_img, alpha])
    res = swap_mouth(s_img, s_lm, rgba, t_lm, source_fit=s_fit, target_fit=t_fit)
    assert res.image.shape == rgba.shape
    np.testing.assert_array_equal(res.image[..., 3], alpha)
    np.testing.assert_array_equal(res.image[~res.mask], rgba[~res.mask])
    # grey target (einstein) from a colour source stays grey
    res = _swap(photos, "image_0010", "einstein")
    assert res.image.ndim == 2 and res.image.dtype == np.uint8
    # 16-bit target
    t16 = t_img.astype(np.uint16) * 257
    res16 = swap_mouth(s_img, s_lm, t16, t_lm, source_fit=s_fit, target_fit=t_fit)
    assert res16.image.dtype == np.uint16
    np.testing.assert_array_equal(res16.image[~res16.mask], t16[~res16.mask])
    res8 = swap_mouth(s_img, s_lm, t_img, t_lm, source_fit=s_fit, target_fit=t_fit)
    np.testing.assert_array_equal(res16.mask, res8.mask)
    d = np.abs(res16.image[res8.mask] / 257.0 - res8.image[res8.mask])
    assert d.mean() < 1.0


def test_inputs_are_not_modified(photos):
    s_img, s_lm, s_fit = photos["takeo"]
    t_img, t_lm, t_fit = photos["image_0010"]
    copies = [a.copy() for a in (s_img, s_lm, t_img, t_lm)]
    swap_mouth(s_img, s_lm, t_img, t_lm, source_fit=s_fit, target_fit=t_fit)
    for a, b in zip((s_img, s_lm, t_img, t_lm), copies, strict=True):
        np.testing.assert_array_equal(a, b)


def test_landmarks_of_another_image_are_refused(photos):
    s_img, s_lm, _ = photos["image_0010"]
    t_img, _, _ = photos["takeo"]
    with pytest.raises(LandmarkError, match="outside the 150x225 image"):
        swap_mouth(s_img, s_lm, t_img, s_lm)
    with pytest.raises(LandmarkError, match="68"):
        swap_mouth(s_img, s_lm[:10], t_img, s_lm)


def test_bad_blend_is_refused(photos):
    with pytest.raises(IglFaceError, match="blend must be one of"):
        _swap(photos, "takeo", "einstein", blend="smudge")
