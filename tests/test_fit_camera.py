"""Camera stages: exact recovery from noise-free correspondences, Euler angles, purity."""

from __future__ import annotations

import numpy as np
import pytest
from fitting_helpers import camera, landmarks, synthetic_model

from igl_face.fitting.api import initial_state
from igl_face.fitting.camera import Camera, euler_from_rotation, rotation_from_euler
from igl_face.registry import registry


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


@pytest.mark.parametrize("angles", [(0, 0, 0), (35, -15, 10), (-40, 20, -15), (10, 5, 170)])
def test_scaled_orthographic_recovers_exact_camera(model, angles):
    true = camera(*angles, scale=1.7, t=(400.0, 300.0))
    state = initial_state(landmarks(model, true), (800, 600), model)
    before = state.landmarks.copy()
    cam = registry.create("camera", "scaled-orthographic").run(state).camera
    np.testing.assert_allclose(cam.rotation, true.rotation, atol=1e-9)
    np.testing.assert_allclose(cam.scale, true.scale, rtol=1e-10)
    np.testing.assert_allclose(cam.translation, true.translation, atol=1e-8)
    np.testing.assert_allclose(np.linalg.det(cam.rotation), 1.0)
    assert state.camera is None and np.array_equal(state.landmarks, before, equal_nan=True)


def test_affine_recovers_exact_matrix(model):
    rng = np.random.default_rng(3)
    A = rng.normal(0, 1.5, (2, 3))
    true = Camera(1.0, np.eye(3), [100.0, 50.0], affine=A)
    state = initial_state(landmarks(model, true), None, model)
    cam = registry.create("camera", "affine").run(state).camera
    np.testing.assert_allclose(cam.matrix, A, atol=1e-10)
    np.testing.assert_allclose(cam.translation, [100.0, 50.0], atol=1e-8)
    R = cam.rotation
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


# ---- under noise: what the estimator guarantees ------------------------------------------------------
# The scaled-orthographic stage is not the maximum-likelihood weak-perspective fit (that is a
# non-linear problem): it fits the affine camera by linear least squares, projects its matrix onto
# the nearest scaled rotation and refits scale and translation for that rotation. Its residual can
# therefore exceed the true camera's (for 31 of these 200 noise draws, by up to 8%). What it does
# guarantee, and what is tested over many noise draws (never one seed), is:
#   1. the affine stage's residual is at most the true camera's (least squares over a superset);
#   2. scale and translation are least-squares optimal for the chosen rotation (zero gradient);
#   3. it is exact without noise (tests above) and its error shrinks in proportion to the noise.
SEEDS = range(200)


def _noisy(model, seed, noise=1.0):
    rng = np.random.default_rng(seed)
    yaw, pitch, roll = rng.uniform(-40, 40), rng.uniform(-20, 20), rng.uniform(-15, 15)
    true = camera(yaw, pitch, roll)
    L = landmarks(model, true, noise=noise, rng=rng)
    state = initial_state(L, None, model)
    P = model.mean[model.landmark_vertices[state.active]]
    return true, state, P, L[state.active]


def test_affine_stage_residual_is_at_most_the_true_cameras(model):
    from igl_face.fitting.camera import affine_camera

    for seed in SEEDS:
        true, _, P, L = _noisy(model, seed)
        A, t = affine_camera(P, L)
        fitted = np.linalg.norm(P @ A.T + t - L)
        assert fitted <= np.linalg.norm(true.project(P) - L) * (1 + 1e-12) + 1e-9, seed


def test_scale_and_translation_are_optimal_for_the_rotation(model):
    stage = registry.create("camera", "scaled-orthographic")
    for seed in SEEDS:
        _, state, P, L = _noisy(model, seed)
        cam = stage.run(state).camera
        r = cam.project(P) - L  # residuals; M p is the unscaled projection
        Mp = (cam.project(P) - cam.translation) / cam.scale
        assert np.abs(r.sum(axis=0)).max() <= 1e-8 * np.abs(L).max() * len(L), seed  # d/dt = 0
        assert abs((Mp * r).sum()) <= 1e-8 * np.abs(Mp).max() * np.abs(L).max() * len(L), seed  # d/ds = 0


def test_error_shrinks_with_the_noise(model):
    """Median rotation error over the draws is proportional to the noise (first-order consistent)."""
    stage = registry.create("camera", "scaled-orthographic")

    def median_error(noise):
        errs = []
        for seed in SEEDS:
            true, state, _, _ = _noisy(model, seed, noise)
            R = stage.run(state).camera.rotation
            errs.append(np.degrees(np.arccos(np.clip((np.trace(R.T @ true.rotation) - 1) / 2, -1, 1))))
        return float(np.median(errs))

    e1, e4 = median_error(1.0), median_error(0.25)
    assert e1 < 5.0  # degrees, at 1 px of noise on a face about 200 px across
    assert 2.5 < e1 / e4 < 6.0  # a quarter of the noise: about a quarter of the error


def test_euler_round_trip_and_sign():
    for y, p, r in [(30, -10, 5), (-40, 20, -15), (0, 0, 90)]:
        np.testing.assert_allclose(euler_from_rotation(rotation_from_euler(y, p, r)), (y, p, r), atol=1e-9)
    # positive yaw turns the face (+z) towards image right (+x)
    assert rotation_from_euler(30, 0, 0)[0] @ np.array([0, 0, 1.0]) > 0
    assert Camera(1, rotation_from_euler(12, 3, 4), [0, 0]).euler_angles[0] == pytest.approx(12)
