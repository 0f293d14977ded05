"""fit(): identity recovery, the result's contract, stage choice, and clear errors on bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import data_path
from fitting_helpers import camera, landmarks, synthetic_model

import igl_face
from igl_face.errors import LandmarkError, ModelError, PluginError
from igl_face.fitting.api import fit
from igl_face.fitting.model import MorphableModel


@pytest.fixture(scope="module")
def model():
    return synthetic_model()


def test_identity_and_pose_recovered_from_noise_free_landmarks(model):
    rng = np.random.default_rng(7)
    a = rng.standard_normal(model.n_identity)
    cam = camera(-30, 12, 8, scale=2.5)
    r = fit(landmarks(model, cam, a), (640, 480), model=model, noise_px=1e-2, max_iterations=30)
    np.testing.assert_allclose(r.identity, a, atol=1e-3)
    np.testing.assert_allclose(r.camera.rotation, cam.rotation, atol=1e-4)
    np.testing.assert_allclose(r.vertices, model.shape(a), atol=1e-2)
    assert r.converged and r.rms_residual_px < 1e-3


def test_expression_recovered(model):
    rng = np.random.default_rng(8)
    a = rng.standard_normal(model.n_identity)
    e = np.array([0.8, 0.0, 0.5])
    r = fit(landmarks(model, camera(15), a, e), model=model, noise_px=1e-2, max_iterations=30)
    np.testing.assert_allclose(r.expression, e, atol=1e-3)
    assert (r.expression >= 0).all()


def test_noisy_fit_beats_the_mean_and_prior_shrinks(model):
    rng = np.random.default_rng(9)
    errs, errs_mean = [], []
    for _ in range(10):
        a = rng.standard_normal(model.n_identity)
        L = landmarks(model, camera(rng.uniform(-30, 30), rng.uniform(-10, 10)), a, noise=1.0, rng=rng)
        r = fit(L, model=model, noise_px=1.0)
        errs.append(np.linalg.norm(r.vertices - model.shape(a), axis=1).mean())
        errs_mean.append(np.linalg.norm(model.mean - model.shape(a), axis=1).mean())
        weak = fit(L, model=model, noise_px=1.0)
        strong = fit(L, model=model, noise_px=50.0)
        assert np.linalg.norm(strong.identity) < np.linalg.norm(weak.identity)
    assert np.mean(errs) < 0.5 * np.mean(errs_mean)


def test_refine_lowers_the_energy_of_the_seed_fit(model):
    rng = np.random.default_rng(10)
    a = rng.standard_normal(model.n_identity)
    L = landmarks(model, camera(25, -10), a, noise=1.0, rng=rng)

    def energy(r):
        res = r.residuals[np.isfinite(r.residuals)]
        return (res**2).sum() / 1.0**2 + r.identity @ r.identity + r.expression @ r.expression

    seed = fit(L, model=model, noise_px=1.0, refine=None, max_iterations=3)
    joint = fit(L, model=model, noise_px=1.0, max_iterations=3)
    assert energy(joint) <= energy(seed) + 1e-9
    assert joint.history[-1]["rms_residual_px"] <= seed.history[-1]["rms_residual_px"] + 1e-6


def test_result_contract(model):
    L = landmarks(model, camera(10), noise=0.5)
    L[20] = np.nan
    before = L.copy()
    r = fit(L, (640, 480), model=model)
    assert np.array_equal(L, before, equal_nan=True)
    assert r.vertices.shape == (model.n_vertices, 3) and not r.vertices.flags.writeable
    assert r.projected.shape == (68, 2) and r.residuals.shape == (68,)
    assert np.isnan(r.projected[20]).all() and np.isnan(r.residuals[20]) and r.correspondences[20] == -1
    ok = r.correspondences >= 0
    np.testing.assert_allclose(r.projected[ok], r.camera.project(r.vertices[r.correspondences[ok]]))
    np.testing.assert_allclose(r.residuals[ok], np.linalg.norm(r.projected[ok] - L[ok], axis=1))
    assert r.camera.project(r.vertices).shape == (model.n_vertices, 2)
    mesh = r.mesh
    assert mesh.instance is not None and np.array_equal(mesh.instance.identity, r.identity)
    np.testing.assert_allclose(mesh.V, r.vertices)
    assert len(r.history) == r.iterations and all("rms_residual_px" in h for h in r.history)
    assert "correspondences" in r.history[0]
    d = json.loads(json.dumps(r.to_dict()))
    assert d["iterations"] == r.iterations and len(d["residuals"]) == 68 and d["residuals"][20] is None
    assert set(d["camera"]) >= {"scale", "rotation", "translation", "yaw"}


def test_landmark_file_and_stage_choice(model, tmp_path):
    L = landmarks(model, camera(5))
    p = tmp_path / "a.pts"
    body = "\n".join("nan nan" if np.isnan(x) else f"{x} {y}" for x, y in L)
    p.write_text(f"version: 1\nn_points: 68\n{{\n{body}\n}}\n")
    r = fit(p, model=model, camera="affine", contour="convex-hull", refine="none", max_iterations=4)
    assert r.camera.affine is not None and r.stages["refine"] is None
    assert r.stages["contour"].name == "convex-hull"
    r2 = fit(L, model=model, contour=("model-contour", {"sides": "both"}))
    assert r2.stages["contour"].sides == "both"
    with pytest.raises(PluginError, match=r"model-contur|did you mean"):
        fit(L, model=model, contour="model-contur")
    with pytest.raises(PluginError):
        fit(L, model=model, max_iterations=0)


def _bad(model, **changes):
    L = landmarks(model, camera(5))
    for i, v in changes.get("rows", {}).items():
        L[i] = v
    return L


def test_bad_input(model, tmp_path):
    L = landmarks(model, camera(5))
    few = np.full((68, 2), np.nan)
    few[model.landmark_vertices >= 0][:3]
    idx = np.flatnonzero(model.landmark_vertices >= 0)[:3]
    few[idx] = L[idx]
    with pytest.raises(LandmarkError, match="only 3 usable"):
        fit(few, model=model)
    line = L.copy()
    ok = np.isfinite(line[:, 0])
    line[ok, 1] = 2.0 * line[ok, 0] + 1.0
    with pytest.raises(LandmarkError, match="collinear"):
        fit(line, model=model)
    inf = L.copy()
    inf[30, 0] = np.inf
    with pytest.raises(LandmarkError, match=r"infinite|finite"):
        fit(inf, model=model)
    with pytest.raises(LandmarkError):
        fit(L[:67], model=model)
    with pytest.raises(LandmarkError):
        fit(L[:, :1], model=model)
    with pytest.raises(LandmarkError):
        fit("not landmarks at all", model=model)
    bad = tmp_path / "bad.pts"
    bad.write_text("version: 1\nn_points: 68\n{\n1 2\nthree 4\n}\n")
    with pytest.raises(LandmarkError, match=r"bad\.pts"):
        fit(bad, model=model)
    with pytest.raises(LandmarkError, match="image_size"):
        fit(L, (0, 480), model=model)
    with pytest.raises(LandmarkError, match="image_size"):
        fit(L, "big", model=model)


def test_mismatched_model_and_mapping(model):
    L = landmarks(model, camera(5))
    lm = np.full(68, -1)
    lm[[36, 45, 30]] = model.landmark_vertices[[36, 45, 30]]
    few = MorphableModel(model.mean, model.identity_basis, model.identity_std, model.expression_basis,
                         model.faces, lm, model.contour_right, model.contour_left)
    with pytest.raises(ModelError, match="mapping"):
        fit(L, model=few)
    lm2 = model.landmark_vertices.copy()
    lm2[30] = model.n_vertices + 5
    with pytest.raises(ModelError):
        MorphableModel(model.mean, model.identity_basis, model.identity_std, model.expression_basis,
                       model.faces, lm2, model.contour_right, model.contour_left)
    with pytest.raises(ModelError):
        fit(L, model=object())


@pytest.mark.needs_data
def test_real_photo_fit():
    pts = data_path("faces/image_0010.pts")
    data_path("sfm/sfm_shape_3448.bin")
    sfm = igl_face.load_model("sfm")
    from igl_face.fitting.landmarks import load_landmarks

    L = load_landmarks(pts)
    eye = np.linalg.norm(L[36] - L[45])
    mapped = sfm.landmark_vertices >= 0
    for contour in ("model-contour", "convex-hull"):
        r = fit(L, (1280, 1024), model=sfm, contour=contour)
        assert np.nanmean(r.residuals[mapped]) / eye < 0.05
        assert -45 < r.camera.euler_angles[0] < -10  # she turns to her right (image left)
    seed = fit(L, (1280, 1024), contour="convex-hull", refine=None)
    assert np.nanmean(seed.residuals[mapped]) / eye < 0.06


@pytest.mark.parametrize(
    "kind,name",
    [(k, n) for k in ("camera", "contour", "expression", "identity", "refine")
     for n in igl_face.registry.names(k)],
)
def test_stage_conformance(kind, name):
    from igl_face.testing import check_plugin

    check_plugin(kind, name)


def test_single_view_refine_matches_general_path(model):
    from igl_face.fitting.api import initial_state
    from igl_face.fitting.driver import make_fitter

    rng = np.random.default_rng(11)
    a = rng.standard_normal(model.n_identity)
    L = landmarks(model, camera(20, -5, 3), a, np.array([0.3, 0.0, 0.2]), noise=0.5, rng=rng)
    f = make_fitter(model, noise_px=0.5)
    s = initial_state(L, None, model)
    s = f.identity.run([f.expression.run(f.contour.run(f.camera.run(s)))])
    fast, = f.refine.run(s)
    assert fast.diagnostics["refine_steps"] < f.refine.max_steps
    slow, = f.refine._run_numpy(s)
    np.testing.assert_allclose(fast.identity, slow.identity, atol=1e-8)
    np.testing.assert_allclose(fast.expression, slow.expression, atol=1e-8)
    np.testing.assert_allclose(fast.camera.rotation, slow.camera.rotation, atol=1e-10)
    assert fast.diagnostics["energy"] == pytest.approx(slow.diagnostics["energy"], rel=1e-10)
    start, = f.refine.set_params(max_steps=0).run(s)
    assert fast.diagnostics["energy"] < start.diagnostics["energy"]


def test_fitted_mesh_goes_into_face_ik(model):
    from igl_face.deform.handles import Handles

    rng = np.random.default_rng(12)
    a = rng.standard_normal(model.n_identity)
    r = fit(landmarks(model, camera(10), a, noise=0.5, rng=rng), model=model)
    mesh = r.mesh
    idx = np.flatnonzero(model.landmark_vertices >= 0)[:6]
    verts = model.landmark_vertices[idx]
    handles = Handles.at_rest(mesh.V, verts)
    targets = mesh.V[verts] + np.array([0.0, 2.0, 0.0])
    prepared = igl_face.registry.create("deformer", "face-ik").prepare(mesh, handles)
    V = prepared.solve(targets)
    assert V.shape == mesh.V.shape
    before = np.linalg.norm(mesh.V[verts] - targets)
    assert np.linalg.norm(V[verts] - targets) < before
