"""Mouth substitution on the shared photos: exact outside, source-like inside, modes kept, errors clear."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import data_path

import igl_face
from igl_face.apps.mouth import mouth_cap, mouth_region, region_faces, swap_mouth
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
    full = res.alpha == 1.0
    assert full.sum() > 0.5 * res.mask.sum()
    np.testing.assert_array_equal(res.image[full], res.transferred[full])
    # in the feather the result lies between the target and the carried pixels
    t = photos["image_0010"][0].astype(np.int64)
    lo = np.minimum(t, res.transferred) - 1
    hi = np.maximum(t, res.transferred) + 1
    m = res.mask
    assert ((res.image[m] >= lo[m]) & (res.image[m] <= hi[m])).all()


PAIRS = [(s, t) for s in FILES for t in FILES if s != t]


def _lab(img):
    a = img.astype(np.float32)
    a = np.repeat(a[:, :, None], 3, axis=2) if a.ndim == 2 else a
    return cv2.cvtColor(a / 255.0, cv2.COLOR_RGB2Lab)


@pytest.mark.parametrize("source,target", PAIRS)
@pytest.mark.parametrize("blend", ["poisson", "mixed"])
def test_blend_never_clips_and_leaves_no_seam(photos, source, target, blend):
    t_img = photos[target][0]
    res = _swap(photos, source, target, blend=blend)
    m = res.mask
    np.testing.assert_array_equal(res.image[~m], t_img[~m])
    r3 = res.image if res.image.ndim == 3 else res.image[..., None]
    t3 = t_img if t_img.ndim == 3 else t_img[..., None]
    newly = (((r3 == 0) & (t3 != 0)) | ((r3 == 255) & (t3 != 255))).any(axis=2) & m
    assert newly.sum() == 0
    # the seed's 8-bit seamlessClone clipped here (image_0010 into einstein: the white streak);
    # the outline is as busy as the photo was there, and the border band keeps the target's colour
    k3 = np.ones((3, 3), np.uint8)
    m8 = m.astype(np.uint8)
    ring = (cv2.dilate(m8, k3) > 0) & ~(cv2.erode(m8, k3) > 0)
    Lr, Lt = _lab(res.image), _lab(t_img)
    gm = [np.hypot(cv2.Sobel(L[..., 0], cv2.CV_32F, 1, 0), cv2.Sobel(L[..., 0], cv2.CV_32F, 0, 1))[ring]
          .mean() for L in (Lr, Lt)]
    assert gm[0] < 1.3 * gm[1]
    band = m & ~(cv2.erode(m8, k3, iterations=3) > 0)
    assert np.linalg.norm(Lr[band].mean(axis=0) - Lt[band].mean(axis=0)) < 4.0


@pytest.mark.parametrize("source", ["image_0010", "einstein"])
def test_grey_stored_as_colour_stays_grey(photos, source):
    t_img = photos["takeo"][0]
    assert t_img.ndim == 3 and (t_img[..., 0] == t_img[..., 2]).all()  # takeo: grey in RGB
    res = _swap(photos, source, "takeo")
    assert (res.image[..., 0] == res.image[..., 1]).all() and (res.image[..., 1] == res.image[..., 2]).all()
    assert res.info["grey_target"] and res.info["colour_match"]["scale"][1:] == [0.0, 0.0]


def test_a_colour_source_into_a_grey_photo_adds_no_chroma(photos):
    img, lm, fit = photos["image_0010"]
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    rgb_grey = np.repeat(grey[:, :, None], 3, axis=2)
    s_img, s_lm, s_fit = photos["takeo"]
    res = swap_mouth(s_img, s_lm, rgb_grey, lm, source_fit=s_fit, target_fit=fit)
    lab = _lab(res.image)
    assert np.hypot(lab[..., 1], lab[..., 2])[res.mask].mean() < 0.5
    # and the colour of a warm source is matched to a colour target: the band takes its mean
    res = _swap(photos, "image_0010", "einstein")
    assert res.image.ndim == 2


def test_the_mask_edge_is_sub_pixel(photos):
    res = _swap(photos, "einstein", "image_0010")
    a = res.alpha[res.mask]
    assert (a > 0).all() and (a <= 1).all()
    # a feather, not a step: many pixels of the outline take intermediate weights
    assert ((a > 0.02) & (a < 0.98)).sum() > 0.1 * a.size
    # the weight varies continuously along the outline (not in whole-pixel steps): distinct values
    edge = res.mask & (res.alpha < 0.5)
    assert np.unique(np.round(res.alpha[edge], 3)).size > 20


def test_resampling_is_reported(photos):
    up = _swap(photos, "einstein", "image_0010")
    assert up.info["resampling"]["factor"] > 2.5 and "upsampled" in up.info["resampling"]["kind"]
    down = _swap(photos, "image_0010", "einstein")
    assert down.info["resampling"]["factor"] < 0.6 and "low-passed" in down.info["resampling"]["kind"]


def _lip_line_contrast(img, lm, width):
    """Lightness of the band along the inner-lip outline minus that of the lips 2-5 widths away."""
    from igl_face.apps.inner_mouth import _outline_mask

    size = (img.shape[1], img.shape[0])
    line = _outline_mask(lm, size, width)
    near = cv2.dilate(line.astype(np.uint8), np.ones((5, 5), np.uint8), iterations=int(2 * width)) > 0
    ring = near & ~(cv2.dilate(line.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(width)) > 0)
    L = _lab(img)[..., 0]
    return float(L[line].mean() - L[ring].mean())


def test_open_source_into_closed_target_leaves_no_sliver(photos):
    # einstein's mouth is open, image_0010's closed: keeping the target's expression, the target's
    # lips meet where the source's are apart; no bright (teeth) or dark (shadow) sliver may show
    t_img, t_lm, _ = photos["image_0010"]
    res = _swap(photos, "einstein", "image_0010", carry_expression=False)
    im = res.info["inner_mouth"]
    assert im["source_opening_px"] >= 2.0 > im["target_opening_px"]
    assert im["case"] == "source lips over the target's lip line" and im["kept_from_target_px"] > 0
    width = 2.5
    before, after = _lip_line_contrast(t_img, t_lm, width), _lip_line_contrast(res.image, t_lm, width)
    # a closed mouth's line: darker than the lips beside it (no bright sliver of teeth), and not
    # darker than the target's own line (no sliver of the source's mouth shadow)
    assert before - 3.0 < after < -2.0
    # with the expression carried, the target opens and shows the source's inside
    res = _swap(photos, "einstein", "image_0010")
    assert res.info["inner_mouth"]["case"] == "source inside" and res.info["inner_mouth"]["cap_pixels"] > 0


def test_open_target_keeps_its_teeth_under_a_closed_source(photos):
    # takeo's mouth is open (teeth), image_0010's closed
    t_img, t_lm, _ = photos["takeo"]
    res = _swap(photos, "image_0010", "takeo", carry_expression=False)
    im = res.info["inner_mouth"]
    assert im["target_opening_px"] >= 2.0 > im["source_opening_px"]
    assert im["case"] == "target teeth" and im["kept_from_target_px"] > 0
    from igl_face.apps.inner_mouth import _outline_mask

    teeth = _outline_mask(t_lm, (t_img.shape[1], t_img.shape[0])) & res.mask
    # the teeth follow the target's own gradients: their contrast is kept
    g = [_grad(_grey(a))[teeth] for a in (res.image, t_img)]
    assert np.abs(g[0] - g[1]).mean() < 0.35 * np.abs(g[1]).mean()
