"""Per-landmark weights and the robust losses of the fitter (synthetic model, known answers)."""

from __future__ import annotations

import numpy as np
import pytest
from fitting_helpers import camera, landmarks, synthetic_model

from igl_face.errors import LandmarkError, PluginError
from igl_face.fitting.api import fit
from igl_face.fitting.driver import robust_weights


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


def _truth(model, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 1, model.n_identity)
    cam = camera(12, -6, 3)
    return a, cam, landmarks(model, cam, a, noise=0.5, rng=rng)


def _corrupt(L, seed, n=None, px=30.0):
    """``n`` (default 10%) of the given landmarks moved ``px`` pixels in random directions."""
    rng = np.random.default_rng(100 + seed)
    have = np.flatnonzero(np.isfinite(L[:, 0]))
    bad = rng.choice(have, n or round(0.1 * have.size), replace=False)
    th = rng.uniform(0, 2 * np.pi, bad.size)
    out = L.copy()
    out[bad] += px * np.column_stack([np.cos(th), np.sin(th)])
    return out, bad


def _error(model, r, a, cam):
    """RMS pixel distance of the fitted landmark vertices from their true projections."""
    V = model.shape(a)
    idx = np.flatnonzero(model.landmark_vertices >= 0)
    true = cam.project(V[model.landmark_vertices[idx]])
    fitted = r.camera.project(r.vertices[model.landmark_vertices[idx]])
    return float(np.sqrt(((fitted - true) ** 2).sum(1).mean()))


def test_robust_weights_known_values():
    r = np.array([0.0, 1.0, 2.0, 10.0, 100.0])
    s = 1.4826 * 2.0  # the normalised MAD of r
    hub = robust_weights(r, "huber", floor=0.0)
    np.testing.assert_allclose(hub[:3], 1.0)
    np.testing.assert_allclose(hub[3:], 1.345 * s / r[3:])
    tuk = robust_weights(r, "tukey", floor=0.0)
    u = r / (4.685 * s)
    np.testing.assert_allclose(tuk, np.where(u < 1, (1 - u * u) ** 2, 0.0))
    assert tuk[-1] == 0.0
    # the floor keeps near-exact data from making ordinary residuals outliers
    np.testing.assert_allclose(robust_weights(np.array([0.0, 0.0, 0.0, 3.0]), "huber", floor=5.0), 1.0)
    with pytest.raises(PluginError, match="loss must be"):
        robust_weights(r, "cauchy", floor=0.0)


@pytest.mark.parametrize("loss", ["huber", "tukey"])
def test_robust_loss_resists_corrupted_landmarks(model, loss):
    """10% of the landmarks moved 30 px: the robust fits land nearer the truth than least squares,
    on every draw, and not far from the fit of the clean landmarks."""
    for seed in range(4):
        a, cam, L = _truth(model, seed)
        bad_L, _ = _corrupt(L, seed)
        clean = _error(model, fit(L, model=model), a, cam)
        ls = _error(model, fit(bad_L, model=model), a, cam)
        rob = _error(model, fit(bad_L, model=model, loss=loss), a, cam)
        assert rob < 0.6 * ls, (seed, clean, ls, rob)
        assert rob < clean + 0.5 * (ls - clean), (seed, clean, ls, rob)


def test_robust_loss_changes_little_on_clean_landmarks(model):
    a, cam, L = _truth(model, 7)
    e_ls = _error(model, fit(L, model=model), a, cam)
    for loss in ("huber", "tukey"):
        assert _error(model, fit(L, model=model, loss=loss), a, cam) < 1.5 * e_ls + 0.2


def test_zero_weight_is_a_missing_landmark(model):
    _, _, L = _truth(model, 3)
    bad_L, bad = _corrupt(L, 3)
    w = np.ones(68)
    w[bad] = 0.0
    gone = bad_L.copy()
    gone[bad] = np.nan
    r_w, r_nan = fit(bad_L, model=model, weights=w), fit(gone, model=model)
    np.testing.assert_allclose(r_w.identity, r_nan.identity, atol=1e-8)
    np.testing.assert_allclose(r_w.camera.matrix, r_nan.camera.matrix, atol=1e-8)


def test_low_weights_reduce_a_landmarks_pull(model):
    a, cam, L = _truth(model, 5)
    bad_L, bad = _corrupt(L, 5)
    w = np.ones(68)
    w[bad] = 0.05
    weighted = _error(model, fit(bad_L, model=model, weights=w), a, cam)
    assert weighted < _error(model, fit(bad_L, model=model), a, cam)


def test_uniform_weights_change_nothing_but_the_noise_scale(model):
    """Scaling every weight by c is a landmark noise divided by sqrt(c)."""
    _, _, L = _truth(model, 2)
    r1 = fit(L, model=model, weights=np.full(68, 4.0), noise_px=2.0)
    r2 = fit(L, model=model, noise_px=1.0)
    np.testing.assert_allclose(r1.identity, r2.identity, atol=1e-6)


def test_weights_and_loss_validation(model):
    _, _, L = _truth(model, 1)
    for bad, match in ((np.ones(10), "68 finite"), (-np.ones(68), ">= 0"), (np.zeros(68), "every landmark"),
                       (np.full(68, np.nan), "68 finite"), ("abc", "68")):
        with pytest.raises(LandmarkError, match=match):
            fit(L, model=model, weights=bad)
    with pytest.raises(PluginError, match="loss must be"):
        fit(L, model=model, loss="l1")
    with pytest.raises(PluginError, match="loss_scale"):
        fit(L, model=model, loss="huber", loss_scale=-1.0)
