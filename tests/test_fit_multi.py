"""fit_multi(): one identity across views; more views, better identity."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from fitting_helpers import camera, landmarks, synthetic_model

from igl_face.errors import LandmarkError
from igl_face.fitting.api import fit, fit_multi


@pytest.fixture(scope="module")
def model():
    return synthetic_model(p=12)


def test_joint_fit_recovers_identity_and_every_camera(model):
    rng = np.random.default_rng(2)
    a = rng.standard_normal(model.n_identity)
    cams = [camera(-30, 5), camera(0, -10, 5, scale=1.5), camera(35, 10, -5, scale=2.5)]
    exprs = [np.zeros(3)] * 3
    Ls = [landmarks(model, c, a, e) for c, e in zip(cams, exprs, strict=False)]
    r = fit_multi(Ls, [(640, 480)] * 3, model=model, noise_px=1e-2, max_iterations=30)
    np.testing.assert_allclose(r.identity, a, atol=1e-3)
    assert len(r.views) == 3
    for v, c, e in zip(r.views, cams, exprs, strict=False):
        assert np.array_equal(v.identity, r.identity)
        np.testing.assert_allclose(v.camera.rotation, c.rotation, atol=1e-5)
        np.testing.assert_allclose(v.expression, e, atol=1e-3)
    d = r.to_dict()
    assert len(d["views"]) == 3 and len(d["identity"]) == model.n_identity


def test_identity_error_falls_as_views_are_added(model):
    rng = np.random.default_rng(4)
    by_views = {n: [] for n in range(1, 6)}
    single = []
    for _ in range(20):
        a = rng.standard_normal(model.n_identity)
        V = model.identity_basis @ a
        Ls = [landmarks(model, camera(rng.uniform(-40, 40), rng.uniform(-20, 20), rng.uniform(-15, 15)), a,
                        noise=1.0, rng=rng) for _ in range(5)]
        for n in range(1, 6):
            r = fit_multi(Ls[:n], model=model, noise_px=1.0)
            err = np.linalg.norm((model.identity_basis @ r.identity - V).reshape(-1, 3), axis=1)
            by_views[n].append(err.mean())
        s = fit(Ls[0], model=model, noise_px=1.0)
        single.append(np.linalg.norm((model.identity_basis @ s.identity - V).reshape(-1, 3), axis=1).mean())
    means = [np.mean(by_views[n]) for n in range(1, 6)]
    # falls with every added view (up to sampling noise: one more view of 20 faces may add little)
    assert all(b < 1.05 * a for a, b in itertools.pairwise(means)), means
    assert means[1] < 0.8 * np.mean(single) and means[4] < 0.5 * np.mean(single), means
    np.testing.assert_allclose(means[0], np.mean(single), rtol=1e-6)


def test_bad_multi_input(model):
    L = landmarks(model, camera(5))
    with pytest.raises(LandmarkError):
        fit_multi([], model=model)
    with pytest.raises(LandmarkError, match="image sizes"):
        fit_multi([L, L], [(640, 480)], model=model)
    bad = L.copy()
    bad[40] = np.inf
    with pytest.raises(LandmarkError, match=r"landmarks\[1\]"):
        fit_multi([L, bad], model=model)
