"""The mediapipe detector's algorithm on hand-made inputs (no runtime, no model files, no data):
SSD anchors, box decoding, weighted non-maximum suppression, the letterbox and crop transforms and
their pixel convention; the facemesh468 -> ibug68 mapping table; image validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from igl_face_plugins.detect_mediapipe import (
    FULL_RANGE,
    SHORT_RANGE,
    anchor_centres,
    apply_affine,
    box_iou,
    crop_change,
    decode_boxes,
    face_crop,
    letterbox,
    sigmoid_scores,
    warp_crop,
    weighted_nms,
)

from igl_face.errors import ImageError, LandmarkError
from igl_face.image.detection import (
    DETECTOR_MODEL_FILES,
    FACEMESH_JAW_ENDS,
    FACEMESH_JAW_LOOP,
    FACEMESH_OVAL,
    FACEMESH_TO_IBUG68,
    SCHEMES,
    Detection,
    image_for_detection,
    jaw_blends,
    to_ibug68,
    to_ibug68_confidence,
)


# ---- anchors ---------------------------------------------------------------------------------
def test_short_range_anchors():
    a = anchor_centres(128, SHORT_RANGE["strides"], SHORT_RANGE["interpolated"])
    assert a.shape == (896, 2)
    # stride 8: a 16x16 grid, 2 anchors per cell, row-major
    np.testing.assert_allclose(a[0], [0.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[1], a[0])
    np.testing.assert_allclose(a[2], [1.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[32], [0.5 / 16, 1.5 / 16])
    # three stride-16 layers share one 8x8 grid: 6 anchors per cell
    np.testing.assert_allclose(a[512:518], np.tile([0.5 / 8, 0.5 / 8], (6, 1)))
    np.testing.assert_allclose(a[518], [1.5 / 8, 0.5 / 8])
    np.testing.assert_allclose(a[-1], [7.5 / 8, 7.5 / 8])


def test_full_range_anchors():
    a = anchor_centres(192, FULL_RANGE["strides"], FULL_RANGE["interpolated"])
    assert a.shape == (2304, 2)
    np.testing.assert_allclose(a[0], [0.5 / 48, 0.5 / 48])
    np.testing.assert_allclose(a[1], [1.5 / 48, 0.5 / 48])
    np.testing.assert_allclose(a[48], [0.5 / 48, 1.5 / 48])


# ---- decoding --------------------------------------------------------------------------------
def test_decode_against_hand_made_anchors():
    anchors = np.array([[0.25, 0.5], [0.75, 0.25]])
    raw = np.zeros((2, 16))
    raw[0, :4] = [10, -5, 20, 30]                 # centre offset (10, -5) px, size 20 x 30 px
    raw[0, 4:16] = np.arange(12)                  # keypoint offsets 0..11 px
    raw[1, :4] = [0, 0, 50, 50]
    boxes, kp = decode_boxes(raw, anchors, 100)
    np.testing.assert_allclose(boxes[0], [0.25, 0.30, 0.45, 0.60])  # centre (0.35, 0.45)
    np.testing.assert_allclose(boxes[1], [0.50, 0.00, 1.00, 0.50])
    np.testing.assert_allclose(kp[0], np.arange(12).reshape(6, 2) / 100 + [0.25, 0.5])
    np.testing.assert_allclose(kp[1], np.tile([0.75, 0.25], (6, 1)))


def test_scores():
    s = sigmoid_scores(np.array([[0.0], [1000.0], [-1000.0], [2.0]]))
    np.testing.assert_allclose(s, [0.5, 1 / (1 + math.exp(-100)), 1 / (1 + math.exp(100)),
                                   1 / (1 + math.exp(-2))])


def test_iou():
    b = np.array([0.0, 0.0, 2.0, 2.0])
    others = np.array([[1.0, 0.0, 3.0, 2.0], [2.0, 2.0, 3.0, 3.0], [0.0, 0.0, 2.0, 2.0], [5, 5, 5, 5]])
    np.testing.assert_allclose(box_iou(b, others), [2 / 6, 0.0, 1.0, 0.0])


def test_weighted_nms_blends_overlapping_and_keeps_separate():
    boxes = np.array([[0.0, 0.0, 1.0, 1.0],      # best
                      [5.0, 5.0, 6.0, 6.0],      # separate
                      [0.1, 0.0, 1.1, 1.0],      # IoU 0.9/1.1 with the best: merged into it
                      [0.6, 0.0, 1.6, 1.0]])     # IoU 0.4/1.6 = 0.25 < 0.3: its own detection
    kp = np.stack([np.full((6, 2), v) for v in (1.0, 7.0, 2.0, 3.0)])
    scores = np.array([0.9, 0.8, 0.6, 0.55])
    out = weighted_nms(boxes, kp, scores, 0.3)
    assert [round(s, 6) for _, _, s in out] == [0.9, 0.8, 0.55]
    box, k, _ = out[0]
    np.testing.assert_allclose(box, (0.9 * boxes[0] + 0.6 * boxes[2]) / 1.5)
    np.testing.assert_allclose(k, np.full((6, 2), (0.9 * 1 + 0.6 * 2) / 1.5))
    np.testing.assert_allclose(out[1][0], boxes[1])
    np.testing.assert_allclose(out[2][0], boxes[3])
    # the best box absorbs the fourth too when the threshold is lower
    assert len(weighted_nms(boxes, kp, scores, 0.2)) == 2


def test_weighted_nms_is_order_independent():
    rng = np.random.default_rng(3)
    c = rng.uniform(0, 1, (30, 2))
    boxes = np.concatenate([c - 0.1, c + 0.1], axis=1)
    kp = rng.uniform(0, 1, (30, 6, 2))
    scores = rng.uniform(0.5, 1, 30)
    p = rng.permutation(30)
    a, b = weighted_nms(boxes, kp, scores), weighted_nms(boxes[p], kp[p], scores[p])
    assert len(a) == len(b)
    for (ba, ka, sa), (bb, kb, sb) in zip(a, b, strict=True):
        np.testing.assert_allclose(ba, bb)
        np.testing.assert_allclose(ka, kb)
        assert sa == sb


# ---- transforms and the pixel convention -----------------------------------------------------
def test_letterbox_maps_square_to_photo():
    img = np.zeros((100, 200, 3), np.uint8)
    img[:, :100] = 200                                  # the left half bright
    square, A = letterbox(img, 128)
    assert square.shape == (128, 128, 3)
    # 200x100 -> 128x64, centred vertically: rows 32..95 hold the photo, the rest is border
    assert (square[:32] == 0).all() and (square[96:] == 0).all()
    assert (square[40:90, 5:60] == 200).all() and (square[40:90, 70:120] == 0).all()
    np.testing.assert_allclose(apply_affine(A, np.array([[0.0, 32.0], [128.0, 96.0], [64, 64]])),
                               [[0, 0], [200, 100], [100, 50]])


def test_crop_puts_a_pixel_where_the_transform_says():
    img = np.zeros((80, 120, 3), np.uint8)
    img[40, 70] = 255                                   # pixel centre (70.5, 40.5)
    A = face_crop(np.array([60.0, 40.0]), 64.0, 0.0, size=64)
    crop = warp_crop(img, A, 64)
    assert crop[32, 42, 0] == 255 and crop[:, :, 0].sum() == 255
    np.testing.assert_allclose(apply_affine(A, np.array([42.5, 32.5])), [70.5, 40.5])
    # turned by 90 degrees: the crop's x axis along the photo's y (down)
    A = face_crop(np.array([60.0, 40.0]), 64.0, math.pi / 2, size=64)
    crop = warp_crop(img, A, 64)
    assert crop[21, 32, 0] == 255 and crop[:, :, 0].sum() == 255
    np.testing.assert_allclose(apply_affine(A, np.array([32.5, 21.5])), [70.5, 40.5])


def test_crop_of_a_large_region_averages_instead_of_aliasing():
    img = np.zeros((400, 400, 3), np.uint8)
    img[::2] = 255                                      # one-pixel stripes
    A = face_crop(np.array([200.0, 200.0]), 384.0, 0.0, size=48)
    crop = warp_crop(img, A, 48).astype(float)
    # sampled point-wise, the stripes would give 0 or 255 (std ~127); averaged, about mid-grey
    assert abs(crop[8:40, 8:40].mean() - 127.5) < 5 and crop[8:40, 8:40].std() < 30


# ---- images ----------------------------------------------------------------------------------
def test_image_for_detection_layouts():
    g = np.arange(64 * 64, dtype=np.uint8).reshape(64, 64)
    rgb = image_for_detection(g)
    assert rgb.shape == (64, 64, 3) and (rgb[:, :, 1] == g).all()
    np.testing.assert_array_equal(image_for_detection(g.astype(np.uint16) * 257), rgb)
    np.testing.assert_array_equal(image_for_detection(np.dstack([rgb, np.zeros_like(g)])), rgb)
    np.testing.assert_array_equal(image_for_detection(rgb / 255.0), rgb)


@pytest.mark.parametrize(("bad", "match"), [
    ("not an array", "expected an image array"),
    (np.zeros((4, 4, 3), np.uint8), "too small"),
    (np.zeros((64, 64, 2), np.uint8), "expected"),
    (np.full((64, 64), 2.0), r"values in \[0, 1\]"),
    (np.full((64, 64), np.nan), "NaN"),
    (np.zeros((64, 64), np.int32), "uint8 or uint16"),
    (np.zeros((64, 64), bool), "uint8 or uint16"),
])
def test_image_for_detection_errors(bad, match):
    with pytest.raises(ImageError, match=match):
        image_for_detection(bad)


# ---- the mapping -----------------------------------------------------------------------------
def test_mapping_table_is_well_formed():
    assert len(FACEMESH_TO_IBUG68) == 68
    W = SCHEMES["facemesh468"].to_ibug68
    assert W.shape == (68, 468) and (W >= 0).all()
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    oval = set(FACEMESH_OVAL)
    for i, row in enumerate(FACEMESH_TO_IBUG68):
        idx = [j for j, _ in row]
        assert len(idx) == len(set(idx)) and all(0 <= j < 468 for j in idx), f"ibug {i + 1}"
        if i < 17:
            assert set(idx) <= oval, f"jaw point ibug {i + 1} must blend face-oval points"
    rel = SCHEMES["facemesh468"].reliability
    assert rel.shape == (68,) and ((rel > 0) & (rel <= 1)).all()
    # the chin (ibug 9) is FaceMesh's chin point (152); the two eyes' blends share no point
    assert W[8].argmax() == 152
    right_eye, left_eye = set(np.flatnonzero(W[36:42].sum(0))), set(np.flatnonzero(W[42:48].sum(0)))
    assert right_eye and left_eye and not right_eye & left_eye


def test_mapping_applies_the_blends():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 500, (468, 2))
    L = to_ibug68(P, "facemesh468")
    for i in (17, 30, 36, 48, 67):
        want = sum(w * P[j] for j, w in FACEMESH_TO_IBUG68[i])
        np.testing.assert_allclose(L[i], want / sum(w for _, w in FACEMESH_TO_IBUG68[i]))
    np.testing.assert_allclose(L[:17], jaw_blends(P, FACEMESH_JAW_LOOP, FACEMESH_JAW_ENDS) @ P)
    # the mapping does not depend on where the face is, how large or how turned in the photo
    # (similarities keep arc-length ratios); the inner blends commute with any affine map
    c, s = math.cos(0.4), math.sin(0.4)
    S = 1.7 * np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(to_ibug68(P @ S.T + [5, -7], "facemesh468"), L @ S.T + [5, -7])
    M = np.array([[0.8, -0.3], [0.4, 1.1]])
    np.testing.assert_allclose(to_ibug68(P @ M.T + [5, -7], "facemesh468")[17:],
                               L[17:] @ M.T + [5, -7])
    np.testing.assert_array_equal(to_ibug68(L, "ibug68"), L)
    c = to_ibug68_confidence(np.full(468, 0.8), "facemesh468")
    np.testing.assert_allclose(c, 0.8 * SCHEMES["facemesh468"].reliability)
    with pytest.raises(LandmarkError, match=r"expected \(468,2\)"):
        to_ibug68(P[:100], "facemesh468")
    with pytest.raises(LandmarkError, match="unknown landmark scheme"):
        to_ibug68(P, "facemesh999")


def test_detection_object():
    P = np.random.default_rng(1).uniform(0, 100, (468, 2))
    d = Detection(np.array([0.0, 0, 100, 100]), 0.9, P, "facemesh468", np.ones(468))
    a = d.ibug68()
    a[:] = 0
    assert np.isfinite(d.ibug68()).all() and d.ibug68().any(), "ibug68() must return a copy"
    assert d.area == 10000
    doc = d.to_dict(native=True)
    assert len(doc["landmarks"]) == 68 and len(doc["native"]["landmarks"]) == 468


def test_model_checksums_pinned_once():
    from igl_face.fitting.model_io import sources

    assert sources()["detector"]["files"] == DETECTOR_MODEL_FILES
    assert all(len(v) == 64 for v in DETECTOR_MODEL_FILES.values())
    assert len(sources()["detector"]["wheel"]["sha256"]) == 64


def test_area_downscale_keeps_corner_coordinates():
    from igl_face_plugins.detect_mediapipe import area_downscale

    img = np.zeros((103, 157, 3), np.uint8)
    img[40:44, 60:64] = 200                      # a 4x4 block, corners (60, 40) to (64, 44)
    small = area_downscale(img, 4)
    assert small.shape == (25, 39, 3)            # the last 3 rows and 1 column dropped
    assert small[10, 15, 0] == 200 and small[:, :, 0].sum() == 200   # (60, 40) / 4 = (15, 10)
    assert area_downscale(img, 1) is img


# ---- the FaceMesh mirror permutation ---------------------------------------------------------
def test_facemesh_mirror_is_an_involution_pairing_left_and_right():
    from igl_face_plugins.detect_mediapipe import FACEMESH_MIRROR

    m = np.asarray(FACEMESH_MIRROR)
    assert sorted(m.tolist()) == list(range(468))
    np.testing.assert_array_equal(m[m], np.arange(468))
    # outer and inner eye corners, mouth corners swap sides; nose tip and chin are on the plane
    for a, b in ((33, 263), (133, 362), (61, 291), (234, 454)):
        assert m[a] == b and m[b] == a
    assert m[1] == 1 and m[152] == 152 and m[10] == 10
    # the face oval maps onto itself, traversed the other way round from the forehead
    oval = list(FACEMESH_OVAL)
    mirrored = [int(m[i]) for i in oval]
    assert mirrored == [oval[0], *oval[:0:-1]]


def test_crop_change_measures_shift_and_scale_against_the_side():
    A = face_crop(np.array([100.0, 80.0]), 50.0, 0.3)
    assert crop_change(A, A) == pytest.approx(0.0, abs=1e-12)
    assert crop_change(A, face_crop(np.array([105.0, 80.0]), 50.0, 0.3)) == pytest.approx(0.1)
    assert crop_change(A, face_crop(np.array([100.0, 80.0]), 60.0, 0.3)) == pytest.approx(0.2)
    assert crop_change(A, face_crop(np.array([100.0, 80.0]), 50.0, 1.0)) == pytest.approx(0.0, abs=1e-9)


def test_jaw_points_are_spaced_evenly_along_the_outline():
    """ibug 1, 9 and 17 at their places along the loop, the others evenly between by arc length;
    a side seen foreshortened (a turned face's far side) takes the shorter steps."""
    loop = list(FACEMESH_JAW_LOOP)
    n = len(loop)
    # the loop on a half circle, its points unevenly spaced along it
    u = np.linspace(0.0, 1.0, n) ** 1.3
    th = np.pi * (1.0 - u)
    P = np.zeros((468, 2))
    P[loop] = np.column_stack([100 * np.cos(th), 100 * np.sin(th)])
    ends = (1.5, 12.0, 23.25)
    W = jaw_blends(P, loop, ends)
    assert W.shape == (17, 468) and (W >= 0).all()
    np.testing.assert_allclose(W.sum(1), 1.0)
    assert all(np.count_nonzero(w) <= 2 for w in W) and set(np.flatnonzero(W.sum(0))) <= set(loop)
    J = W @ P
    np.testing.assert_allclose(J[0], 0.5 * (P[loop[1]] + P[loop[2]]))
    np.testing.assert_allclose(J[8], P[loop[12]])
    np.testing.assert_allclose(J[16], 0.75 * P[loop[23]] + 0.25 * P[loop[24]])
    # even steps along the circle (the chords between points on one circle: equal angles)
    ang = np.arctan2(J[:, 1], J[:, 0])
    steps = -np.diff(ang)
    np.testing.assert_allclose(steps[:8], steps[0], rtol=2e-2)
    np.testing.assert_allclose(steps[8:], steps[8], rtol=2e-2)
    # squash the right side (x < 0) to a third: its steps shrink, the other side's do not
    Q = P.copy()
    Q[:, 0] = np.where(Q[:, 0] < 0, Q[:, 0] / 3, Q[:, 0])
    K = jaw_blends(Q, loop, ends) @ Q
    d_left = np.linalg.norm(np.diff(K[8:], axis=0), axis=1).mean()
    d_right = np.linalg.norm(np.diff(K[:9], axis=0), axis=1).mean()
    assert d_right < 0.8 * d_left
