"""Face IK: the MAP coefficients under the model prior, checked against a brute-force solve."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import data_path
from igl_face_plugins.deform_face_ik import FaceIK
from scipy.optimize import lsq_linear

from igl_face import DeformError, Handles, Mesh, PluginError, registry
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.solvers import bounded_least_squares


def toy_model(p: int = 8, q: int = 4, kind: str = "blendshapes", seed: int = 0) -> MorphableModel:
    """A morphable model on a 7x7 grid with random smooth-ish bases."""
    rng = np.random.default_rng(seed)
    s = 7
    x, y = np.meshgrid(np.linspace(-50, 50, s), np.linspace(-50, 50, s))
    mean = np.c_[x.ravel(), y.ravel(), 10 * np.cos(x.ravel() / 40) * np.cos(y.ravel() / 40)]
    idx = np.arange(s * s).reshape(s, s)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    n3 = mean.size
    return MorphableModel(
        mean=mean,
        identity_basis=rng.normal(scale=3.0, size=(n3, p)),
        identity_std=np.linspace(5, 1, p),
        expression_basis=rng.normal(scale=4.0, size=(n3, q)),
        expression_kind=kind,
        faces=F,
        landmark_vertices=np.full(68, -1),
        contour_right=np.zeros(0, np.int64),
        contour_left=np.zeros(0, np.int64),
        name="toy",
    )


def brute_force(model, handles, targets, sigma, center=None, lo=None, hi=None):
    """The MAP coefficients by a dense bounded least-squares solve of the whole problem."""
    B = np.hstack([model.identity_basis, model.expression_basis])
    d = B.shape[1]
    C = handles.constraint_matrix(model.n_vertices).toarray()
    S = np.kron(C, np.eye(3))
    w = np.ones(handles.k) if handles.weights is None else handles.weights
    sw = np.repeat(np.sqrt(w), 3)[:, None] / sigma
    A = np.vstack([sw * (S @ B), np.eye(d)])
    prior = np.zeros(d) if center is None else center
    rhs = np.r_[sw[:, 0] * (targets.ravel() - S @ model.mean.ravel()), prior]
    if lo is None:
        lo = np.r_[np.full(model.n_identity, -np.inf), model.expression_bounds[:, 0]]
        hi = np.r_[np.full(model.n_identity, np.inf), model.expression_bounds[:, 1]]
    res = lsq_linear(A, rhs, bounds=(lo, hi), method="bvls", tol=1e-15)
    return res.x


def solve(mesh, handles, targets, **params):
    params.setdefault("relative", False)  # the brute-force references put the prior on the coefficients
    prepared = registry.create("deformer", "face-ik", **params).prepare(mesh, handles)
    V = prepared.solve(targets)
    return V, prepared.info


@pytest.fixture
def toy():
    return toy_model()


def test_registered_with_capabilities():
    cls = registry.get("deformer", "face-ik")
    assert cls is FaceIK
    assert {"needs_model", "surface_handles", "soft_handles", "approximate_handles"} <= cls.capabilities


def test_mesh_without_instance_is_refused(toy):
    mesh = Mesh(toy.mean, toy.faces)
    with pytest.raises(DeformError, match="morphable-model instance"):
        FaceIK().prepare(mesh, Handles.at_rest(mesh.V, [0, 5]))


def test_edited_instance_is_refused(toy):
    mesh = toy.mesh()
    V = mesh.V.copy()
    V[3] += 1.0
    edited = Mesh(V, mesh.F, instance=mesh.instance)
    with pytest.raises(DeformError, match="differ from its model instance"):
        FaceIK().prepare(edited, Handles.at_rest(V, [0, 5]))


def test_nothing_to_solve_is_refused(toy):
    mesh = toy.mesh()
    with pytest.raises(DeformError, match="nothing to solve"):
        FaceIK(identity=False, expression=False).prepare(mesh, Handles.at_rest(mesh.V, [0]))


@pytest.mark.parametrize("sigma", [0.3, 1.0, 10.0])
def test_matches_brute_force_with_bounds_soft_and_surface_handles(toy, sigma):
    rng = np.random.default_rng(1)
    mesh = toy.mesh(expression=np.array([0.2, 0.0, 0.5, 0.1]))
    fid = rng.choice(len(toy.faces), 3, replace=False)
    bary = rng.dirichlet(np.ones(3), size=3)
    surf = Handles.from_surface_points(mesh.F, fid, bary, np.zeros((3, 3)))
    verts = rng.choice(toy.n_vertices, 4, replace=False)
    vertices = np.r_[surf.vertex_ids, np.repeat(verts[:, None], 3, axis=1)]
    b = np.r_[surf.bary, np.tile([1.0, 0, 0], (4, 1))]
    handles = Handles(vertices, b, np.zeros((7, 3)), weights=rng.uniform(0.5, 2.0, 7))
    for trial in range(5):
        targets = handles.points(mesh.V) + rng.normal(scale=8.0, size=(7, 3))
        V, info = solve(mesh, handles, targets, sigma=sigma)
        ref = brute_force(toy, handles, targets, sigma)
        c = np.r_[info["identity"], info["expression"]]
        np.testing.assert_allclose(c, ref, atol=1e-8, err_msg=f"trial {trial}")
        np.testing.assert_allclose(V, toy.shape(ref[:8], ref[8:]), atol=1e-8 * mesh.bbox_diagonal)
        assert (info["expression"] >= 0).all()
        err = np.linalg.norm(handles.points(V) - targets, axis=1).max()
        assert info["handle_error"] == pytest.approx(err, rel=1e-9, abs=1e-12)


def test_some_bounds_are_active_and_respected(toy):
    mesh = toy.mesh()
    handles = Handles.at_rest(mesh.V, [0, 10, 24, 40, 48])
    rng = np.random.default_rng(2)
    active = 0
    for _ in range(10):
        targets = mesh.V[handles.indices] + rng.normal(scale=5.0, size=(5, 3))
        _, info = solve(mesh, handles, targets)
        assert (info["expression"] >= 0).all()
        active += info["active_bounds"]
    assert active > 0, "the test never exercised the bounded path"


def test_pca_expression_has_no_bounds():
    model = toy_model(kind="pca")
    mesh = model.mesh()
    handles = Handles.at_rest(mesh.V, [0, 10, 24, 40, 48])
    rng = np.random.default_rng(3)
    targets = mesh.V[handles.indices] + rng.normal(scale=5.0, size=(5, 3))
    _, info = solve(mesh, handles, targets)
    assert (info["expression"] < 0).any()
    np.testing.assert_allclose(np.r_[info["identity"], info["expression"]],
                               brute_force(model, handles, targets, 1.0), atol=1e-8)


def test_recovers_true_coefficients_from_another_instance(toy):
    rng = np.random.default_rng(4)
    start = toy.mesh()
    a_true = rng.normal(size=8)
    e_true = np.array([0.7, 0.0, 0.3, 1.2])
    goal = toy.shape(a_true, e_true)
    idx = rng.choice(toy.n_vertices, 10, replace=False)
    handles = Handles.at_rest(start.V, idx)
    V, info = solve(start, handles, goal[idx], sigma=1e-6)
    np.testing.assert_allclose(info["identity"], a_true, atol=1e-6)
    np.testing.assert_allclose(info["expression"], e_true, atol=1e-6)
    np.testing.assert_allclose(V, goal, atol=1e-6)
    assert info["handle_error"] < 1e-9 * start.bbox_diagonal * 1e3


def test_surface_point_moves_to_its_target(toy):
    rng = np.random.default_rng(5)
    start = toy.mesh()
    goal = toy.shape(rng.normal(size=8), np.array([0.2, 0.4, 0.0, 0.0]))
    fid = rng.choice(len(toy.faces), 12, replace=False)
    bary = rng.dirichlet(np.ones(3), size=12)
    handles = Handles.from_surface_points(start.F, fid, bary, np.zeros((12, 3)))
    targets = handles.points(goal)
    V, _ = solve(start, handles, targets, sigma=1e-6)
    np.testing.assert_allclose(handles.points(V), targets, atol=1e-6)


def test_prior_keeps_absurd_drags_plausible(toy):
    mesh = toy.mesh()
    handles = Handles.at_rest(mesh.V, [24])
    targets = mesh.V[[24]] + np.array([[0.0, 0.0, 1000.0]])
    norms = []
    for sigma in (1e-3, 1.0, 30.0, 300.0):
        _, info = solve(mesh, handles, targets, sigma=sigma)
        norms.append(np.linalg.norm(np.r_[info["identity"], info["expression"]]))
    assert all(a > b for a, b in itertools.pairwise(norms)), norms
    assert norms[-1] < 3.0, "a large handle noise must leave the face near the model mean"


def test_rest_targets_and_relative_prior(toy):
    rng = np.random.default_rng(6)
    mesh = toy.mesh(rng.normal(size=8), np.array([0.5, 0.2, 0.0, 0.1]))
    handles = Handles.at_rest(mesh.V, [0, 24, 48])
    V_rel, info = solve(mesh, handles, handles.targets, relative=True)
    np.testing.assert_allclose(V_rel, mesh.V, atol=1e-9 * mesh.bbox_diagonal)
    np.testing.assert_allclose(info["identity"], mesh.instance.identity, atol=1e-9)
    _V_abs, info_abs = solve(mesh, handles, handles.targets)
    assert np.linalg.norm(np.r_[info_abs["identity"], info_abs["expression"]]) < np.linalg.norm(
        np.r_[mesh.instance.identity, mesh.instance.expression]
    )
    # the mean face with rest targets is already the MAP estimate
    mean = toy.mesh()
    V0, _info0 = solve(mean, Handles.at_rest(mean.V, [0, 24]), mean.V[[0, 24]])
    np.testing.assert_allclose(V0, mean.V, atol=1e-12 * mean.bbox_diagonal)


def test_frozen_identity_or_expression(toy):
    rng = np.random.default_rng(7)
    mesh = toy.mesh(rng.normal(size=8), np.array([0.5, 0.2, 0.0, 0.1]))
    handles = Handles.at_rest(mesh.V, [0, 24, 48])
    targets = handles.targets + rng.normal(scale=3.0, size=(3, 3))
    _, info = solve(mesh, handles, targets, identity=False)
    np.testing.assert_array_equal(info["identity"], mesh.instance.identity)
    assert not np.allclose(info["expression"], mesh.instance.expression)
    _, info = solve(mesh, handles, targets, expression=False)
    np.testing.assert_array_equal(info["expression"], mesh.instance.expression)
    lo = np.r_[np.full(8, -np.inf)]
    B = toy.identity_basis
    S = np.kron(handles.constraint_matrix(toy.n_vertices).toarray(), np.eye(3))
    base = toy.mean.ravel() + toy.expression_basis @ mesh.instance.expression
    ref = lsq_linear(np.vstack([S @ B, np.eye(8)]), np.r_[targets.ravel() - S @ base, np.zeros(8)],
                     bounds=(lo, -lo)).x
    np.testing.assert_allclose(info["identity"], ref, atol=1e-8)


def test_inputs_are_not_modified(toy):
    mesh = toy.mesh()
    handles = Handles.at_rest(mesh.V, [0, 24])
    targets = np.array(handles.targets) + 1.0
    before = targets.copy()
    prepared = FaceIK().prepare(mesh, handles)
    V1 = prepared.solve(targets)
    V2 = prepared.solve(targets)
    np.testing.assert_array_equal(targets, before)
    np.testing.assert_array_equal(V1, V2)
    assert V1 is not V2 and not np.shares_memory(V1, V2)
    assert prepared.instance().model is toy


@pytest.mark.parametrize("seed", range(20))
def test_bounded_solver_matches_lsq_linear(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 9))
    R = rng.normal(size=(m + 3, m))
    Q = R.T @ R + 0.1 * np.eye(m)
    y0 = rng.normal(scale=2.0, size=m)
    lo = np.where(rng.random(m) < 0.8, rng.uniform(-1.0, 0.0, m), -np.inf)
    hi = np.where(rng.random(m) < 0.5, rng.uniform(0.2, 1.0, m), np.inf)
    y = bounded_least_squares(Q, Q @ y0, lo, hi)
    Lc = np.linalg.cholesky(Q).T
    ref = lsq_linear(Lc, Lc @ y0, bounds=(lo, hi), method="bvls", tol=1e-15).x
    np.testing.assert_allclose(y, ref, atol=1e-9)
    assert (y >= lo).all() and (y <= hi).all()


def test_surrey_face_model_ten_handles():
    data_path("sfm/sfm_shape_3448.bin")
    import igl_face

    model = igl_face.load_model("sfm")
    rng = np.random.default_rng(8)
    mesh = model.mesh(rng.normal(size=model.n_identity) * 0.5)
    idx = model.landmark_vertices[[30, 36, 45, 48, 54, 57, 8 + 9, 19, 24, 62]]
    idx = idx[idx >= 0]
    handles = Handles.at_rest(mesh.V, idx)
    targets = handles.targets + rng.normal(scale=3.0, size=handles.targets.shape)
    V, info = solve(mesh, handles, targets)
    ref = brute_force(model, handles, targets, 1.0)
    np.testing.assert_allclose(np.r_[info["identity"], info["expression"]], ref, atol=1e-7)
    np.testing.assert_allclose(V, model.shape(ref[: model.n_identity], ref[model.n_identity:]),
                               atol=1e-9 * mesh.bbox_diagonal)
    assert (info["expression"] >= 0).all()


@pytest.mark.parametrize("params", [{"sigma": 0.0}, {"sigma": "oops"}, {"sigma": True}, {"identity": "yes"}])
def test_bad_parameters_are_named(toy, params):
    mesh = toy.mesh()
    with pytest.raises(PluginError, match=f"parameter {next(iter(params))}="):
        FaceIK(**params).prepare(mesh, Handles.at_rest(mesh.V, [0]))


@pytest.mark.parametrize("k", [2, 6])  # 3k < d maps targets straight to vertices; 3k >= d does not
def test_relative_prior_matches_brute_force(toy, k):
    rng = np.random.default_rng(9)
    mesh = toy.mesh(rng.normal(size=8), np.array([0.05, 0.3, 0.0, 0.02]))
    handles = Handles.at_rest(mesh.V, rng.choice(toy.n_vertices, k, replace=False))
    c0 = np.r_[mesh.instance.identity, mesh.instance.expression]
    for _ in range(4):
        targets = handles.targets + rng.normal(scale=4.0, size=(k, 3))
        V, info = solve(mesh, handles, targets, relative=True, sigma=0.5)
        ref = brute_force(toy, handles, targets, 0.5, center=c0)
        np.testing.assert_allclose(np.r_[info["identity"], info["expression"]], ref, atol=1e-8)
        np.testing.assert_allclose(V, toy.shape(ref[:8], ref[8:]), atol=1e-8 * mesh.bbox_diagonal)


def test_default_prior_is_relative_to_the_fitted_instance(toy):
    """Editing a fitted face: the default keeps the face nearer where it was than the absolute prior."""
    rng = np.random.default_rng(11)
    mesh = toy.mesh(rng.normal(size=8) * 1.5, np.array([0.3, 0.0, 0.2, 0.0]))
    handles = Handles.at_rest(mesh.V, [24])
    drag = np.array([[0.0, 0.0, 5.0]])
    V = registry.create("deformer", "face-ik").prepare(mesh, handles).solve(handles.targets + drag)
    V_abs = registry.create("deformer", "face-ik", relative=False).prepare(mesh, handles).solve(
        handles.targets + drag)
    moved, moved_abs = (np.linalg.norm(X - mesh.V, axis=1) for X in (V, V_abs))
    assert moved.max() < moved_abs.max() and moved.mean() < moved_abs.mean()
