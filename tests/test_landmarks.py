"""Landmark files and arrays: every format, missing points, and clear errors."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
from conftest import data_path

from igl_face.errors import LandmarkError
from igl_face.fitting import landmarks as L
from igl_face.fitting.landmarks import (
    as_landmarks,
    check_landmarks_in_image,
    load_landmarks,
    save_landmarks,
)


@pytest.fixture
def lm():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(100, 500, 68), rng.uniform(50, 400, 68)]).round(3)
    return a


def write_pts(path, pts, header="version: 1\nn_points: {n}\n"):
    body = "\n".join(f"{x} {y}" for x, y in pts)
    path.write_text(header.format(n=len(pts)) + "{\n" + body + "\n}\n")
    return path


# ---- formats -------------------------------------------------------------------------------------
def test_real_pts_files():
    p = data_path("faces/image_0010.pts")
    a = load_landmarks(p)
    assert a.shape == (68, 2) and a.dtype == np.float64
    np.testing.assert_allclose(a[0], [611.284152, 272.773913])
    check_landmarks_in_image(a, (1280, 1024))
    assert a[L.RIGHT_EYE_OUTER, 0] < a[L.LEFT_EYE_OUTER, 0]  # frontal photo: the face's right is image left
    assert a[L.CHIN, 1] > a[L.NOSE_TIP, 1] > a[L.RIGHT_EYE_OUTER, 1]  # y grows downwards
    for name in ("einstein.pts", "takeo.pts"):
        assert np.isfinite(load_landmarks(data_path(f"faces/{name}"))).all()


def test_pts_round_trip_and_nan(tmp_path, lm):
    lm[[3, 60]] = np.nan
    p = tmp_path / "a.pts"
    save_landmarks(p, lm)
    back = load_landmarks(p)
    np.testing.assert_allclose(back, lm, atol=1e-6)
    assert np.isnan(back[[3, 60]]).all() and np.isfinite(np.delete(back, [3, 60], axis=0)).all()


def test_pts_without_header_and_with_comments(tmp_path, lm):
    p = write_pts(tmp_path / "b.pts", lm, header="# exported\n")
    np.testing.assert_allclose(load_landmarks(p), lm)


def test_ljson_v2_is_y_x_and_zero_based(tmp_path, lm):
    pts = [[y - 1, x - 1] for x, y in lm]
    pts[5] = None
    pts[7] = [None, None]
    p = tmp_path / "a.ljson"
    p.write_text(json.dumps({"version": 2, "labels": [], "landmarks": {"points": pts}}))
    back = load_landmarks(p)
    expect = lm.copy()
    expect[[5, 7]] = np.nan
    np.testing.assert_allclose(back, expect)


def test_ljson_matches_pts_of_the_same_menpo_export(tmp_path, lm):
    """menpo writes .pts as (x, y) + 1 and .ljson as its own (y, x): both must read the same."""
    menpo_points = np.column_stack([lm[:, 1], lm[:, 0]]) - 1  # menpo's (y, x), 0-based
    pts = write_pts(tmp_path / "m.pts", menpo_points[:, ::-1] + 1)
    lj = tmp_path / "m.ljson"
    lj.write_text(json.dumps({"version": 2, "labels": [], "landmarks": {"points": menpo_points.tolist()}}))
    np.testing.assert_allclose(load_landmarks(pts), load_landmarks(lj), atol=1e-9)


def test_ljson_v3_groups_and_v1(tmp_path, lm):
    yx = (lm[:, ::-1] - 1).tolist()
    p = tmp_path / "g.ljson"
    p.write_text(json.dumps({"version": 3, "groups": {
        "face_ibug_68": {"landmarks": {"points": yx}, "labels": []},
        "bbox": {"landmarks": {"points": [[0, 0], [1, 1], [2, 2], [3, 3]]}, "labels": []}}}))
    np.testing.assert_allclose(load_landmarks(p), lm)
    p.write_text(json.dumps({"version": 1, "groups": [{"label": "all",
                                                       "landmarks": [{"point": q} for q in yx]}]}))
    np.testing.assert_allclose(load_landmarks(p), lm)
    p.write_text(json.dumps({"version": 3, "groups": {
        "a": {"landmarks": {"points": yx}}, "b": {"landmarks": {"points": yx}}}}))
    with pytest.raises(LandmarkError, match="2 landmark groups"):
        load_landmarks(p)


def test_plain_json(tmp_path, lm):
    p = tmp_path / "a.json"
    pts = lm.tolist()
    pts[10] = None
    pts[11] = [None, 3.0]
    p.write_text(json.dumps(pts))
    back = load_landmarks(p)
    assert np.isnan(back[[10, 11]]).all()
    np.testing.assert_allclose(np.delete(back, [10, 11], 0), np.delete(lm, [10, 11], 0))
    p.write_text(json.dumps({"points": lm.tolist()}))
    np.testing.assert_allclose(load_landmarks(p), lm)


@pytest.mark.parametrize(
    "fmt",
    ["{x},{y}", "{x};{y}", "{x} {y}", "{x}, {y}"],
)
def test_csv_delimiters(tmp_path, lm, fmt):
    p = tmp_path / "a.csv"
    p.write_text("\n".join(fmt.format(x=x, y=y) for x, y in lm) + "\n")
    np.testing.assert_allclose(load_landmarks(p), lm)


def test_csv_header_columns_and_missing(tmp_path, lm):
    rows = [f"{i},{x},{y}" for i, (x, y) in enumerate(lm)]
    rows[4] = "4,,"
    rows[9] = "9,nan,nan"
    p = tmp_path / "a.csv"
    p.write_text("# landmarks\nindex,x,y\n" + "\n".join(rows) + "\n")
    back = load_landmarks(p)
    assert np.isnan(back[[4, 9]]).all()
    np.testing.assert_allclose(np.delete(back, [4, 9], 0), np.delete(lm, [4, 9], 0))
    txt = tmp_path / "a.txt"
    txt.write_text("x y\n" + "\n".join(f"{x} {y}" for x, y in lm))
    np.testing.assert_allclose(load_landmarks(txt), lm)


# ---- errors --------------------------------------------------------------------------------------
def test_wrong_number_of_points(tmp_path, lm):
    for ext, writer in ((".pts", lambda p, a: write_pts(p, a)),
                        (".json", lambda p, a: p.write_text(json.dumps(a.tolist()))),
                        (".csv", lambda p, a: p.write_text("\n".join(f"{x},{y}" for x, y in a)))):
        p = tmp_path / f"short{ext}"
        writer(p, lm[:67])
        with pytest.raises(LandmarkError, match=r"short\.\w+: 67 points, expected 68"):
            load_landmarks(p)


@pytest.mark.parametrize(
    "text,match",
    [
        ("version: 1\nn_points: 68\n{\n1 2\n", "no closing"),
        ("version: 1\nn_points: 68\n1 2\n3 4\n", r"bad\.pts:3: not an ibug .pts file"),
        ("hello\n", "not an ibug .pts file"),
        ("n_points: lots\n{\n}\n", r"bad\.pts:1: bad n_points"),
        ("n_points: 2\n{\n1 2\n3 x\n}\n", r"bad\.pts:4: 'x' is not a number"),
        ("n_points: 2\n{\n1 2\n3\n}\n", r"bad\.pts:4: expected 'x y'"),
        ("n_points: 3\n{\n1 2\n3 4\n}\n", "header says n_points 3, the file has 2 points"),
        ("", "no '{' line"),
    ],
)
def test_malformed_pts(tmp_path, text, match):
    p = tmp_path / "bad.pts"
    p.write_text(text)
    with pytest.raises(LandmarkError, match=match):
        load_landmarks(p)


def test_infinite_values(tmp_path, lm):
    lm[12, 0] = np.inf
    p = write_pts(tmp_path / "inf.pts", lm)
    with pytest.raises(LandmarkError, match=r"inf\.pts: infinite coordinates at point\(s\) \[13\]"):
        load_landmarks(p)
    with pytest.raises(LandmarkError, match="infinite"):
        as_landmarks(lm)


@pytest.mark.parametrize(
    "name,text,match",
    [
        ("a.json", "[[1, 2], [3", "malformed JSON"),
        ("a.json", '{"landmarks": {"points": []}}', "name it .ljson"),
        ("a.json", '{"pts": []}', "expected"),
        ("a.json", '[[1, 2, 3]]', "point 1 is"),
        ("a.json", '[[1, "two"]]', "'two' is not a number"),
        ("a.json", '[[1, true]]', "True is not a number"),
        ("a.ljson", '[]', "expected a JSON object"),
        ("a.ljson", '{"version": 2}', "no landmarks.points"),
        ("a.csv", "x,y\n1,2\n3\n", r"a\.csv:3: expected"),
        ("a.csv", "1,2\n3,four\n", r"a\.csv:2: 'four' is not a number"),
        ("a.csv", "1,2,3\n", r"a\.csv:1: expected x,y"),
        ("a.csv", "a,b,c\n1,2,3\n", "names no 'x' and 'y' columns"),
        ("a.xyz", "1 2", "unknown landmark file type '.xyz'"),
    ],
)
def test_malformed_files(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(LandmarkError, match=match):
        load_landmarks(p)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(LandmarkError, match="landmark file not found"):
        load_landmarks(tmp_path / "none.pts")
    b = tmp_path / "bin.pts"
    b.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(LandmarkError, match="not a text file"):
        load_landmarks(b)


# ---- arrays --------------------------------------------------------------------------------------
def test_as_landmarks_arrays(lm, tmp_path):
    given = lm.copy()
    given[2, 0] = np.nan  # half a point missing: the whole point is missing
    out = as_landmarks(given)
    assert np.isnan(out[2]).all() and np.isfinite(given[2, 1])  # the caller's array is unchanged
    out[0] = 0
    assert given[0, 0] != 0
    np.testing.assert_array_equal(as_landmarks(lm.tolist()), lm)
    np.testing.assert_array_equal(as_landmarks(lm[:5], n=5), lm[:5])
    p = write_pts(tmp_path / "p.pts", lm)
    np.testing.assert_allclose(as_landmarks(str(p)), lm)
    np.testing.assert_allclose(as_landmarks(p), lm)


@pytest.mark.parametrize(
    "obj,match",
    [
        (np.zeros((68, 3)), r"must be \(68,2\)"),
        (np.zeros(136), r"must be \(68,2\)"),
        (np.zeros((60, 2)), "60 points, expected 68"),
        ([["a", "b"]] * 68, "not an array of numbers"),
        ([[1, 2], [3]], "not an array of numbers"),
        (np.zeros((68, 2), complex), "not an array of real numbers"),  # was a ComplexWarning, then fitted
    ],
)
def test_as_landmarks_errors(obj, match):
    with pytest.raises(LandmarkError, match=match):
        as_landmarks(obj)


def test_check_landmarks_in_image(lm):
    check_landmarks_in_image(lm, (640, 480))
    check_landmarks_in_image(lm, np.zeros((480, 640, 3), np.uint8))
    partly = lm.copy()
    partly[:20, 0] = -30  # a face cut by the frame is fine
    check_landmarks_in_image(partly, (640, 480))
    with pytest.raises(LandmarkError, match=r"68 of 68 points fall outside the 64x48 image"):
        check_landmarks_in_image(lm * 100, (64, 48))
    with pytest.raises(LandmarkError, match="every point is missing"):
        check_landmarks_in_image(np.full((68, 2), np.nan), (640, 480))


# ---- the ibug-68 scheme ----------------------------------------------------------------------------
def test_names_and_regions():
    assert len(L.IBUG68_NAMES) == 68 == len(set(L.IBUG68_NAMES))
    assert L.IBUG68_NAMES[L.RIGHT_EYE_OUTER] == "right-eye-outer" and L.RIGHT_EYE_OUTER == 36
    assert L.IBUG68_NAMES[L.LEFT_EYE_OUTER] == "left-eye-outer" and L.LEFT_EYE_OUTER == 45
    assert L.IBUG68_NAMES[L.CHIN] == "chin" and L.IBUG68_NAMES[L.NOSE_TIP] == "nose-tip"
    parts = np.concatenate([L.JAW, L.BROWS, L.NOSE, L.EYES, L.MOUTH])
    np.testing.assert_array_equal(np.sort(parts), np.arange(68))
    np.testing.assert_array_equal(L.INNER_MOUTH, np.arange(60, 68))
    np.testing.assert_array_equal(L.MOUTH, np.arange(48, 68))
    assert set(L.CONTOUR_RIGHT) | {L.CHIN} | set(L.CONTOUR_LEFT) == set(L.JAW)
    with pytest.raises(ValueError):
        L.MOUTH[0] = 1  # shared constants are read-only


def test_mirror():
    M = L.MIRROR
    np.testing.assert_array_equal(M[M], np.arange(68))
    assert set(M[L.RIGHT_EYE]) == set(L.LEFT_EYE) and set(M[L.RIGHT_BROW]) == set(L.LEFT_BROW)
    assert set(M[L.CONTOUR_RIGHT]) == set(L.CONTOUR_LEFT) and M[L.CHIN] == L.CHIN
    assert M[L.RIGHT_EYE_OUTER] == L.LEFT_EYE_OUTER and M[L.MOUTH_RIGHT_CORNER] == L.MOUTH_LEFT_CORNER
    for k in np.nonzero(np.arange(68) != M)[0]:
        a, b = L.IBUG68_NAMES[k], L.IBUG68_NAMES[M[k]]
        if "right" in a or "left" in a:
            assert a.replace("right", "#").replace("left", "right").replace("#", "left") == b


def test_mirror_of_a_real_face_is_a_face():
    """Mirroring the image x and renumbering with MIRROR keeps each point near its own region."""
    a = load_landmarks(data_path("faces/image_0010.pts"))
    m = a[L.MIRROR].copy()
    m[:, 0] = 1280 - m[:, 0]
    assert m[L.RIGHT_EYE_OUTER, 0] < m[L.LEFT_EYE_OUTER, 0]
    assert m[L.CONTOUR_RIGHT, 0].mean() < m[L.CONTOUR_LEFT, 0].mean()


@pytest.mark.parametrize(
    "name,text",
    [
        ("s.ljson", '{"groups": 5}'), ("s.ljson", '{"groups": {"a": 5}}'),
        ("s.ljson", '{"groups": {"a": {"landmarks": 5}}}'),
        ("s.ljson", '{"groups": {"a": {"landmarks": {"points": 5}}}}'), ("s.ljson", '{"groups": [5]}'),
        ("s.ljson", '{"groups": [{"landmarks": 5}]}'), ("s.ljson", '{"landmarks": {"points": {"a": 1}}}'),
        ("s.json", '{"points": 5}'), ("s.json", "null"), ("s.json", '[{"point": 5}]'),
        ("s.json", "[[Infinity, 1]]"), ("s.json", '[[1, [2]]]'),
    ],
)
def test_odd_structures_are_landmark_errors(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(LandmarkError, match=name.replace(".", r"\.")):
        load_landmarks(p)


def test_fuzzed_files_never_crash(tmp_path):
    """Random edits of valid files load as 68 points or raise LandmarkError, never anything else."""
    import random

    rng = random.Random(0)
    valid = {".pts": "version: 1\nn_points: 68\n{\n" + "1.5 2.5\n" * 68 + "}\n",
             ".json": json.dumps(np.ones((68, 2)).tolist()),
             ".ljson": json.dumps({"landmarks": {"points": np.ones((68, 2)).tolist()}}),
             ".csv": "x,y\n" + "1,2\n" * 68}
    alphabet = "0123456789.,;{}[]\"\n -eEnaNinfx:#"
    for ext, text in valid.items():
        p = tmp_path / f"f{ext}"
        for _ in range(100):
            t = list(text)
            for _ in range(rng.randint(1, 4)):
                k = rng.randrange(len(t)) if t else 0
                r = rng.random()
                if r < 0.4 and t:
                    del t[k]
                elif r < 0.8:
                    t.insert(k, rng.choice(alphabet))
                else:
                    t = t[:k]
            p.write_text("".join(t))
            with contextlib.suppress(LandmarkError):
                assert load_landmarks(p).shape == (68, 2)


def test_a_pts_row_of_three_numbers_is_refused(lm, tmp_path):
    """``x y z`` rows (a 3D .pts file, a typo) were read as ``x y``, the third number dropped."""
    p = write_pts(tmp_path / "a.pts", lm)
    text = p.read_text().splitlines()
    text[5] += " 7"
    p.write_text("\n".join(text) + "\n")
    with pytest.raises(LandmarkError, match=r"a\.pts:6: expected 'x y' \(two numbers\)"):
        load_landmarks(p)


def test_a_point_absurdly_far_from_the_image_is_refused(lm):
    """One point at 1e300 (the others on the face) was fitted, then overflowed drawing the overlay."""
    bad = lm.copy()
    bad[5] = [1e300, 200.0]
    with pytest.raises(LandmarkError, match=r"point\(s\) \[6\] lie absurdly far outside the 640x480 image"):
        check_landmarks_in_image(bad, (640, 480))
    near = lm.copy()
    near[5] = [-900.0, 200.0]  # off the frame, but within a few image sizes: a cut face
    check_landmarks_in_image(near, (640, 480))


def test_a_csv_row_longer_than_its_header_is_refused(lm, tmp_path):
    """Under an ``x,y`` header, a row ``1,2,3`` was read as (1, 2), its third value dropped."""
    p = tmp_path / "a.csv"
    p.write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in lm[:67]) + "\n1,2,3\n")
    with pytest.raises(LandmarkError, match=r"a\.csv:69: expected 2 columns, got '1,2,3'"):
        load_landmarks(p)
    p.write_text("id,x,y,score\n" + "\n".join(f"{i},{x},{y},0.9" for i, (x, y) in enumerate(lm)) + "\n")
    np.testing.assert_allclose(load_landmarks(p), lm)  # extra columns named by the header are fine
