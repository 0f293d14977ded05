"""The fit overlay: cropped to the face with every landmark inside, distinct markers, a legend."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

import igl_face
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import read_image
from igl_face.image.overlay import (
    POINT_STYLES,
    PointStyle,
    draw_fit,
    draw_marker,
    face_box,
    fit_box,
)

FILES = {"image_0010": "image_0010.png", "einstein": "einstein.jpg", "takeo": "takeo.ppm"}


@pytest.fixture(scope="module")
def fits():
    data_path("sfm")
    model = igl_face.load_model("sfm")
    out = {}
    for name, f in FILES.items():
        img = read_image(data_path(f"faces/{f}"))
        lm = load_landmarks(data_path(f"faces/{name}.pts"))
        out[name] = (img, igl_face.fit(lm, image_size=(img.shape[1], img.shape[0]), model=model))
    return out


@pytest.mark.parametrize("name", list(FILES))
def test_crop_contains_every_landmark_and_fitted_point(fits, name):
    img, r = fits[name]
    h, w = img.shape[:2]
    x0, y0, x1, y1 = fit_box(r, (w, h))
    assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
    for P in (r.landmarks, r.projected):
        P = P[np.isfinite(P).all(axis=1)]
        inside_img = (P >= 0).all(axis=1) & (P[:, 0] < w) & (P[:, 1] < h)
        Q = P[inside_img]
        assert ((Q[:, 0] > x0) & (Q[:, 0] < x1) & (Q[:, 1] > y0) & (Q[:, 1] < y1)).all()
    pic = draw_fit(img, r)
    assert pic.dtype == np.uint8 and pic.ndim == 3
    # the picture is the crop at a readable size: aspect kept, longer side between 640 and 1024
    assert 640 <= max(pic.shape[:2]) <= 1024
    assert pic.shape[1] / pic.shape[0] == pytest.approx((x1 - x0) / (y1 - y0), rel=0.02)
    if name == "image_0010":  # a large photo: the face is a part of it
        assert (x1 - x0) * (y1 - y0) < 0.6 * w * h


def test_full_is_the_whole_photo(fits):
    img, r = fits["takeo"]
    pic = draw_fit(img, r, full=True)
    assert pic.shape[1] / pic.shape[0] == pytest.approx(img.shape[1] / img.shape[0], rel=0.02)


def test_given_and_fitted_styles_differ_in_colour_and_shape():
    g, f = POINT_STYLES["given"], POINT_STYLES["fitted"]
    assert g.marker != f.marker
    # blue against orange: apart in luminance and in the blue-yellow axis that survives
    # red-green colour blindness
    lum = [0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2] for c in (g.color, f.color)]
    assert abs(lum[0] - lum[1]) > 40 and (g.color[2] - g.color[0]) * (f.color[2] - f.color[0]) < 0


def test_markers_are_drawn_where_the_points_are():
    canvas = np.zeros((40, 80, 3), np.uint8)
    draw_marker(canvas, np.array([[20.0, 20.0]]), POINT_STYLES["given"])
    draw_marker(canvas, np.array([[60.0, 20.0]]), POINT_STYLES["fitted"])
    blue = (canvas[..., 2] > 120) & (canvas[..., 0] < 60)
    orange = (canvas[..., 0] > 150) & (canvas[..., 2] < 60)
    ys, xs = np.nonzero(blue)
    assert blue.sum() > 10 and abs(xs.mean() - 20) < 1.5 and abs(ys.mean() - 20) < 1.5
    ys, xs = np.nonzero(orange)
    assert orange.sum() > 5 and abs(xs.mean() - 60) < 1.5 and abs(ys.mean() - 20) < 1.5


def test_another_kind_of_point_needs_a_style_and_joins_the_crop(fits):
    img, r = fits["image_0010"]
    far = np.array([[50.0, 60.0]])
    with pytest.raises(KeyError, match="no style"):
        draw_fit(img, r, points={"annotator-2": far})
    style = PointStyle((0, 158, 115), "diamond", 4.0, "annotator 2")
    pic = draw_fit(img, r, points={"annotator-2": far}, styles={"annotator-2": style})
    x0, y0, x1, y1 = fit_box(r, (img.shape[1], img.shape[0]), extra=[far])
    assert x0 < 50 and y0 < 60
    assert pic.shape[1] / pic.shape[0] == pytest.approx((x1 - x0) / (y1 - y0), rel=0.02)


def test_face_box_without_points_is_the_image():
    assert face_box(np.full((3, 2), np.nan), (30, 20)) == (0, 0, 30, 20)
