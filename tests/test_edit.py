"""Photo editing: drags are met by every built-in deformer, the photo follows, the background stays."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

import igl_face
from igl_face.apps.edit import edit_photo, warp_field
from igl_face.apps.mouth import mouth_cap, mouth_region
from igl_face.errors import DeformError, HandleError, PluginError
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import read_image
from igl_face.image.raster import rasterize
from igl_face.registry import registry

BUILT_IN = ["arap", "biharmonic", "face-ik", "laplacian"]


@pytest.fixture(scope="module")
def photos():
    out = {}
    data_path("sfm")
    model = igl_face.load_model("sfm")
    for name, f in {"image_0010": "image_0010.png", "takeo": "takeo.ppm"}.items():
        img = read_image(data_path(f"faces/{f}"))
        lm = load_landmarks(data_path(f"faces/{name}.pts"))
        out[name] = (img, lm, igl_face.fit(lm, image_size=(img.shape[1], img.shape[0]), model=model))
    return out


def _deformer(name):
    if name not in registry.names("deformer"):
        pytest.skip(f"deformer '{name}' is not registered (yet)")
    return name


def _far_from_face(fit, res, size, margin):
    """Pixels farther than ``margin`` from both the rest and the deformed projected face."""
    import cv2

    F = fit.model.faces
    m = rasterize(fit.camera.to_image(fit.vertices), F, size).mask
    m |= rasterize(fit.camera.to_image(res.vertices), F, size).mask
    dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5)
    return dist > margin


@pytest.mark.parametrize("name", ["image_0010", "takeo"])
@pytest.mark.parametrize("method", BUILT_IN)
def test_mouth_corner_drag_is_met_within_a_pixel(photos, name, method):
    img, lm, fit = photos[name]
    x0, y0 = lm[48]  # ibug 49, the face's right mouth corner
    drag = (x0, y0, x0 - 10.0, y0)
    res = edit_photo(img, lm, [drag], method=_deformer(method), fit=fit)
    assert res.errors[0] < 1.0
    # the handle is the surface point under the drag start, not a vertex
    start = fit.camera.project(res.handles.points(fit.vertices)[:1])
    np.testing.assert_allclose(start[0], [x0, y0], atol=1e-6)
    assert res.image.shape == img.shape and res.image.dtype == img.dtype
    # far from the face nothing changes; the face itself does
    h, w = img.shape[:2]
    ys, xs = np.nonzero(rasterize(fit.camera.to_image(fit.vertices), fit.model.faces, (w, h)).mask)
    diag = np.hypot(np.ptp(xs), np.ptp(ys))
    far = _far_from_face(fit, res, (w, h), 0.15 * diag + 3)
    assert far.mean() > 0.3
    np.testing.assert_array_equal(res.image[far], img[far])
    assert np.any(res.image != img)
    # the photo follows the mesh: what was at the drag start is now at the drag end
    d = res.displacement[int(y0), int(x0 - 10)]
    assert np.hypot(d[0] - 10.0, d[1]) < 1.5


@pytest.mark.parametrize("method", BUILT_IN)
def test_warp_does_not_tear_at_the_outline(photos, method):
    import cv2

    img, lm, fit = photos["image_0010"]
    x0, y0 = lm[48]
    res = edit_photo(img, lm, [(x0, y0, x0 - 10.0, y0)], method=_deformer(method), fit=fit)
    disp = res.displacement
    reg = mouth_region(fit.model)
    Vc, Fc = mouth_cap(res.vertices, fit.model.faces, reg)
    face = rasterize(fit.camera.to_image(Vc), Fc, (img.shape[1], img.shape[0])).mask
    core = cv2.erode(face.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2) > 0
    for axis in (0, 1):
        jump = np.abs(np.diff(disp, axis=axis)).max(axis=2)
        a = core[:-1] if axis == 0 else core[:, :-1]
        b = core[1:] if axis == 0 else core[:, 1:]
        assert jump[a != b].max() < 1.0  # across the face's edge
        assert jump[~a & ~b].max() < 1.0  # in the background around it


def test_warp_field_is_identity_for_no_motion():
    V = np.array([[10.0, 10.0, 0.0], [50.0, 10.0, 0.0], [10.0, 50.0, 0.0]])
    d = warp_field(V, V[:, :2], np.array([[0, 1, 2]]), (64, 64))
    assert np.abs(d).max() < 1e-4
    moved = V + np.array([3.0, 0.0, 0.0])
    d = warp_field(moved, V[:, :2], np.array([[0, 1, 2]]), (64, 64), fade=0.2)
    np.testing.assert_allclose(d[20, 25], [-3.0, 0.0], atol=1e-5)
    assert np.all(d[63, 63] == 0)


def test_anchors_keep_points_still(photos):
    img, lm, fit = photos["image_0010"]
    x0, y0 = lm[48]
    ax, ay = lm[57]  # ibug 58, lower lip middle
    res = edit_photo(img, lm, [(x0, y0, x0 - 10.0, y0 + 5.0)], method=_deformer("arap"),
                     anchors=[(ax, ay)], fit=fit)
    got = fit.camera.project(res.handles.points(res.vertices)[1:2])[0]
    np.testing.assert_allclose(got, [ax, ay], atol=1e-6)


@pytest.mark.parametrize("layout", ["grey", "rgba", "uint16"])
def test_modes_are_kept(photos, layout):
    img, lm, fit = photos["takeo"]
    if layout == "grey":
        im = img[:, :, 1].copy()
    elif layout == "rgba":
        im = np.dstack([img, np.full(img.shape[:2], 200, np.uint8)])
    else:
        im = img.astype(np.uint16) * 257
    x0, y0 = lm[48]
    res = edit_photo(im, lm, [(x0, y0, x0 - 5.0, y0)], method="face-ik", fit=fit)
    assert res.image.shape == im.shape and res.image.dtype == im.dtype
    if layout == "rgba":
        assert np.all(res.image[..., 3] == 200)


def test_bad_drags_give_clear_errors(photos):
    img, lm, fit = photos["image_0010"]
    with pytest.raises(DeformError, match=r"drag 1 starts off the face at \(5, 5\)"):
        edit_photo(img, lm, [(5, 5, 15, 5)], method="face-ik", fit=fit)
    with pytest.raises(HandleError, match="x0, y0, x1, y1"):
        edit_photo(img, lm, [(5, 5, 15)], method="face-ik", fit=fit)
    with pytest.raises(PluginError, match="no deformer plugin named"):
        edit_photo(img, lm, [(*lm[48], *lm[48])], method="no-such-method", fit=fit)
    x0, y0 = lm[48]
    with pytest.raises(DeformError, match="anchor 1"):
        edit_photo(img, lm, [(x0, y0, x0 + 3, y0)], method="face-ik", anchors=[(1, 1)], fit=fit)


def test_inputs_are_not_modified(photos):
    img, lm, fit = photos["takeo"]
    i0, l0 = img.copy(), lm.copy()
    x0, y0 = lm[48]
    edit_photo(img, lm, [(x0, y0, x0 - 5.0, y0)], method="face-ik", fit=fit)
    np.testing.assert_array_equal(img, i0)
    np.testing.assert_array_equal(lm, l0)
