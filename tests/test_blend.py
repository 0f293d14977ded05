"""Blending pieces on synthetic images: known answers, bounds that hold, grey kept grey."""

from __future__ import annotations

import numpy as np
import pytest

from igl_face.apps.correspondence import low_pass
from igl_face.image.blend import feather, match_colour, poisson_blend, shoulder, to_lab


def _domain(h=40, w=50):
    d = np.zeros((h, w), bool)
    d[8:32, 10:40] = True
    return d


def test_poisson_recovers_the_target_when_the_source_differs_by_a_constant():
    rng = np.random.default_rng(3)
    t = rng.uniform(40, 210, (40, 50, 3))
    d = _domain()
    for offset in (-30.0, 25.0):
        r = poisson_blend(t + offset, t, d, 255.0)
        np.testing.assert_allclose(r, t, atol=1e-8)  # same gradients, border from the target


def test_poisson_keeps_the_source_gradients_inside():
    rng = np.random.default_rng(4)
    t = np.full((40, 50), 120.0)
    s = 100.0 + rng.uniform(-20, 20, (40, 50))
    d = _domain()
    r = poisson_blend(s, t, d, 255.0)
    inner = np.zeros_like(d)
    inner[10:30, 12:38] = True
    # the solution is the source plus a harmonic (smooth) correction: the difference is smooth
    diff = r - s
    lap = 4 * diff[1:-1, 1:-1] - diff[:-2, 1:-1] - diff[2:, 1:-1] - diff[1:-1, :-2] - diff[1:-1, 2:]
    assert np.abs(lap[inner[1:-1, 1:-1]]).max() < 1e-8
    np.testing.assert_array_equal(r[~d], t[~d])


def test_a_bright_seam_over_a_bright_source_cannot_clip():
    # the white streak: a bright target border lifts a source whose own highlights are near 255
    t = np.full((30, 40), 250.0)
    s = np.full((30, 40), 120.0)
    s[12:18, 10:30] = 250.0  # highlights 130 above the source's skin
    d = np.zeros((30, 40), bool)
    d[5:25, 5:35] = True
    r = poisson_blend(s, t, d, 255.0)
    linear_would_be = 250.0 + 130.0
    assert linear_would_be > 255 and r.max() < 254.5 and r.min() > 0.5
    assert np.rint(r).max() <= 254
    # a 16-bit image has its own bound
    r16 = poisson_blend(s * 257, t * 257, d, 65535.0)
    assert r16.max() < 65534.5


def test_shoulder_is_the_identity_in_the_middle_and_bounded_outside():
    v = np.linspace(-100, 400, 2001)
    y = shoulder(v, 255.0)
    mid = (v > 17) & (v < 238)
    np.testing.assert_allclose(y[mid], v[mid])
    assert y.min() > 0.5 and y.max() < 254.5
    assert np.all(np.diff(y) > 0)  # monotone: no reversal of tones
    dy = np.diff(y) / np.diff(v)
    assert np.abs(np.diff(dy)).max() < 0.05  # no kink at the knees: the slope changes gradually (a kink: ~1)


def test_colour_match_gives_a_grey_target_grey_pixels_and_the_band_its_statistics():
    rng = np.random.default_rng(5)
    src = np.dstack([rng.uniform(150, 220, (20, 30)), rng.uniform(90, 140, (20, 30)),
                     rng.uniform(60, 100, (20, 30))]).astype(np.float32)
    g = rng.uniform(80, 160, (20, 30)).astype(np.float32)
    tgt = np.repeat(g[:, :, None], 3, axis=2)
    band = np.ones((20, 30), bool)
    out, m = match_colour(src, tgt, band, 255.0, grey=True)
    assert (out[..., 0] == out[..., 1]).all() and (out[..., 1] == out[..., 2]).all()
    assert m.grey and m.scale[1] == 0 and m.scale[2] == 0
    # colour target: the band's Lab mean is the target's
    tgt2 = np.dstack([g * 0.7, g * 0.9, g * 1.1]).astype(np.float32)
    out2, _ = match_colour(src, tgt2, band, 255.0)
    np.testing.assert_allclose(to_lab(out2, 255.0)[band].mean(axis=0), to_lab(tgt2, 255.0)[band].mean(axis=0),
                               atol=1.0)


def test_feather_is_zero_outside_and_smooth_inside():
    d = np.linspace(-2, 6, 81)
    a = feather(d, 4.0)
    assert (a[d <= 0] == 0).all() and (a[d >= 4] == 1).all()
    assert np.all(np.diff(a) >= 0)


@pytest.mark.parametrize("s", [2.0, 4.0])
def test_low_pass_before_downsampling_removes_what_would_alias(s):
    yy, xx = np.mgrid[0:80, 0:80]
    checker = (((yy + xx) % 2) * 200 + 20).astype(np.uint8)  # the highest frequency there is
    pos = np.dstack([xx + 0.5, yy + 0.5, np.zeros_like(xx)]).astype(np.float64)
    mask = np.ones((80, 80), bool)
    out = low_pass(checker, pos, mask, s)
    # sampled every s pixels, the raw checkerboard keeps its full contrast (aliasing to a flat or
    # a coarse pattern); the filtered one is nearly flat
    assert out[20:60, 20:60].astype(np.float64).std() < 0.2 * checker.astype(np.float64).std()
