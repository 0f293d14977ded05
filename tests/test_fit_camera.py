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


def test_camera_least_squares_under_noise(model):
    """With noise the fitted camera's residual is no larger than the true camera's."""
    true = camera(20, 10, -5)
    L = landmarks(model, true, noise=1.0, rng=np.random.default_rng(1))
    state = initial_state(L, None, model)
    cam = registry.create("camera", "scaled-orthographic").run(state).camera
    P = model.mean[model.landmark_vertices[state.active]]
    fitted = np.linalg.norm(cam.project(P) - L[state.active])
    assert fitted <= np.linalg.norm(true.project(P) - L[state.active]) + 1e-9
    assert abs(cam.euler_angles[0] - 20) < 2


def test_euler_round_trip_and_sign():
    for y, p, r in [(30, -10, 5), (-40, 20, -15), (0, 0, 90)]:
        np.testing.assert_allclose(euler_from_rotation(rotation_from_euler(y, p, r)), (y, p, r), atol=1e-9)
    # positive yaw turns the face (+z) towards image right (+x)
    assert rotation_from_euler(30, 0, 0)[0] @ np.array([0, 0, 1.0]) > 0
    assert Camera(1, rotation_from_euler(12, 3, 4), [0, 0]).euler_angles[0] == pytest.approx(12)
