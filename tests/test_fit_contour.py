"""Contour stages: which correspondences each one chooses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from fitting_helpers import CONTOUR_LEFT, CONTOUR_RIGHT, camera, landmarks, synthetic_model

from igl_face.errors import PluginError
from igl_face.fitting.api import fit, initial_state
from igl_face.fitting.outline import contour_landmarks
from igl_face.registry import registry


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


def _state(model, cam, contour_vertices):
    L = landmarks(model, cam, contour_vertices=contour_vertices)
    return initial_state(L, None, model).replace(camera=cam)


def test_none_drops_outline_landmarks(model):
    cam = camera(10)
    cv = {int(i): int(model.contour_right[0]) for i in CONTOUR_RIGHT}
    s = registry.create("contour", "none").run(_state(model, cam, cv))
    c = contour_landmarks()
    assert (s.correspondences[c] == -1).all() and (s.weights[c] == 0).all()
    assert (s.correspondences[8] == model.landmark_vertices[8])


@pytest.mark.parametrize("yaw", [25.0, -25.0])
def test_model_contour_uses_side_chosen_by_yaw(model, yaw):
    cam = camera(yaw)
    right = model.contour_right[np.linspace(0, model.contour_right.size - 1, 8).astype(int)]
    left = model.contour_left[np.linspace(0, model.contour_left.size - 1, 8).astype(int)]
    cv = {**dict(zip(CONTOUR_RIGHT.tolist(), right.tolist(), strict=True)),
          **dict(zip(CONTOUR_LEFT.tolist(), left.tolist(), strict=True))}
    state = _state(model, cam, cv)
    s = registry.create("contour", "model-contour").run(state)
    used, unused = (CONTOUR_RIGHT, CONTOUR_LEFT) if yaw >= 0 else (CONTOUR_LEFT, CONTOUR_RIGHT)
    assert (s.correspondences[unused] == -1).all()
    xy = cam.project(model.mean)
    for i in used:
        # the chosen vertex projects exactly where the landmark is (it is the nearest candidate)
        np.testing.assert_allclose(xy[s.correspondences[i]], state.landmarks[i], atol=1e-9)
    assert np.isin(s.correspondences[used], model.contour_right if yaw >= 0 else model.contour_left).all()
    both = registry.create("contour", "model-contour", sides="both").run(state)
    assert (both.correspondences[contour_landmarks()] >= 0).all()
    assert np.isin(both.correspondences[CONTOUR_RIGHT], model.contour_right).all()
    assert np.isin(both.correspondences[CONTOUR_LEFT], model.contour_left).all()
    with pytest.raises(PluginError):
        registry.create("contour", "model-contour", sides="up").run(state)


def test_convex_hull_picks_nearest_hull_vertex(model):
    cam = camera(15, 5)
    xy = cam.project(model.mean)
    hull = cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()
    pick = hull[np.linspace(0, hull.size - 1, 16).astype(int)]
    cv = dict(zip(contour_landmarks().tolist(), pick.tolist(), strict=False))
    state = _state(model, cam, cv)
    s = registry.create("contour", "convex-hull").run(state)
    c = contour_landmarks()
    assert np.isin(s.correspondences[c], hull).all()
    np.testing.assert_allclose(xy[s.correspondences[c]], state.landmarks[c], atol=1e-4)
    # a landmark off the hull takes the hull vertex nearest to it
    L = state.landmarks.copy()
    L[0] = xy[hull].mean(0) + np.array([500.0, 0.0])
    s2 = registry.create("contour", "convex-hull").run(state.replace(landmarks=L))
    nearest = hull[np.argmin(np.linalg.norm(xy[hull] - L[0], axis=1))]
    assert s2.correspondences[0] == nearest


@pytest.mark.parametrize("contour", ["model-contour", "convex-hull", "none"])
def test_each_contour_plugin_in_a_fit(model, contour):
    rng = np.random.default_rng(5)
    a = rng.standard_normal(model.n_identity)
    cam = camera(20, 5)
    V = model.shape(a)
    xy = cam.project(V)
    hull = cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()
    side = hull[xy[hull, 0] < np.median(xy[:, 0])][:8]
    cv = dict(zip(CONTOUR_RIGHT.tolist(), side.tolist(), strict=False))
    L = landmarks(model, cam, a, contour_vertices=cv)
    # the outline landmarks are on one side only; with one side chosen by the yaw the fit may
    # settle on the other side (a fixed point that ignores them), so model-contour uses both
    spec = ("model-contour", {"sides": "both"}) if contour == "model-contour" else contour
    r = fit(L, model=model, contour=spec)
    assert r.stages["contour"].name == contour
    c = contour_landmarks()
    used = r.correspondences[c] >= 0
    mapped = model.landmark_vertices >= 0
    if contour == "none":
        assert not used.any()
    elif contour == "model-contour":
        assert used.any()
        assert np.isin(r.correspondences[c][used], np.r_[model.contour_right, model.contour_left]).all()
    else:
        xy = r.camera.project(r.vertices)
        final_hull = cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()
        assert used.any() and np.isin(r.correspondences[c][used], final_hull).all()
        assert np.nanmax(r.residuals[mapped]) < 1.0
    assert np.isfinite(r.residuals[mapped]).all()
