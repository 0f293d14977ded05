"""Laplacian editing: the linear form against a direct KKT solve; the rotated form under twists."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from igl_face_plugins.deform_laplacian import Laplacian, uniform_laplacian

from igl_face import Handles, Mesh, PluginError, registry
from igl_face.deform.arap import arap_energy
from igl_face.testing.deformer import tube


def rotation(axis, angle):
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture(scope="module")
def bar():
    """A long bumpy tube with its two end rings as handle groups 0 (fixed) and 1 (dragged)."""
    na, nz = 16, 30
    V, F = tube(na, nz)
    V = V * [1, 1, 3]
    mesh = Mesh(V, F)
    n = len(V)
    idx = np.r_[np.arange(na), np.arange(n - na, n)]
    h = Handles.at_rest(V, idx, groups=np.r_[np.zeros(na, int), np.ones(na, int)])
    return mesh, h


def twist(h: Handles, angle: float, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = h.targets.copy()
    top = h.groups == 1
    c = T[top].mean(axis=0)
    T[top] = (T[top] - c) @ rotation([0, 0, 1], angle).T + c + shift
    return T


def operators(mesh: Mesh, weights: str):
    V, F = mesh.V, mesh.F
    if weights == "cotangent":
        Lop = sp.csr_matrix(-igl.cotmatrix(V, F))
        W = sp.diags(1.0 / igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal())
    else:
        Lop = uniform_laplacian(F, len(V))
        W = sp.eye(len(V))
    return Lop, W


@pytest.mark.parametrize("weights", ["cotangent", "uniform"])
def test_linear_form_matches_kkt(bar, weights):
    mesh, h = bar
    V = mesh.V
    Lop, W = operators(mesh, weights)
    Q = Lop.T @ W @ Lop
    C = h.constraint_matrix(len(V))
    T = twist(h, 0.8, (0.5, 0.2, -0.3))
    A = sp.bmat([[Q, C.T], [C, None]], format="csc")
    ref = spla.spsolve(A, np.vstack([Lop.T @ W @ (Lop @ V), T]))[: len(V)]
    X = Laplacian(rotate=False, weights=weights).prepare(mesh, h).solve(T)
    assert np.abs(X - ref).max() <= 1e-8 * mesh.bbox_diagonal
    assert np.abs(X[h.indices] - T).max() <= 1e-9 * mesh.bbox_diagonal


@pytest.mark.parametrize("rotate", [False, True])
@pytest.mark.parametrize("weights", ["cotangent", "uniform"])
def test_translation_keeps_every_differential_coordinate(bar, rotate, weights):
    mesh, h = bar
    t = np.array([0.3, -0.7, 1.1])
    X = Laplacian(rotate=rotate, weights=weights).prepare(mesh, h).solve(h.targets + t)
    assert np.abs(X - (mesh.V + t)).max() <= 1e-9 * mesh.bbox_diagonal


def test_cotangent_linear_form_is_biharmonic(bar):
    mesh, h = bar
    T = twist(h, 1.0, (0.3, 0.0, 0.0))
    a = Laplacian(rotate=False).prepare(mesh, h).solve(T)
    b = registry.create("deformer", "biharmonic").prepare(mesh, h).solve(T)
    assert np.abs(a - b).max() <= 1e-9 * mesh.bbox_diagonal


def delta_length_change(mesh: Mesh, X: np.ndarray, weights: str) -> float:
    """Relative change of the lengths of the differential coordinates (the size of the details)."""
    Lop, W = operators(mesh, weights)
    d0 = np.linalg.norm(Lop @ mesh.V, axis=1)
    d1 = np.linalg.norm(Lop @ X, axis=1)
    w = W.diagonal()
    return float(np.sqrt(np.sum(w * (d1 - d0) ** 2) / np.sum(w * d0**2)))


@pytest.mark.parametrize("iterations", [0, 1, 4])
@pytest.mark.parametrize("weights", ["cotangent", "uniform"])
def test_rotated_form_keeps_details_under_a_large_twist(bar, weights, iterations):
    mesh, h = bar
    T = twist(h, 2.0, (0.5, 0.0, 0.0))  # ~115 degrees about the bar's axis, and a shift
    lin = Laplacian(rotate=False, weights=weights).prepare(mesh, h).solve(T)
    p = Laplacian(rotate=True, weights=weights, iterations=iterations).prepare(mesh, h)
    rot = p.solve(T)
    assert np.abs(rot[h.indices] - T).max() <= 1e-9 * mesh.bbox_diagonal
    assert delta_length_change(mesh, rot, weights) < 0.2 * delta_length_change(mesh, lin, weights)
    if weights == "cotangent":  # the ARAP energy measures distortion with the same cotangent weights
        assert arap_energy(mesh.V, rot, mesh.F) < 0.6 * arap_energy(mesh.V, lin, mesh.F)
    first = p.info["path"] != "groups"  # a first solve on the rigid-group path records no energy
    assert len(p.info["energies"]) == iterations + first and p.info["iterations"] == iterations
    Lop, W = operators(mesh, weights)
    d0 = Lop @ mesh.V
    r = Lop @ lin - d0
    e_lin = np.sum(W.diagonal()[:, None] * r * r) / np.sum(W.diagonal()[:, None] * d0 * d0)
    assert p.info["energies"][-1] < 0.1 * e_lin


def test_rotation_refits_lower_the_distortion(bar):
    mesh, h = bar
    T = twist(h, 3.0)
    e = [arap_energy(mesh.V, Laplacian(iterations=it).prepare(mesh, h).solve(T), mesh.F) for it in (0, 2, 8)]
    assert e[0] > e[1] > e[2]


@pytest.mark.parametrize("weights", ["cotangent", "uniform"])
def test_rotated_form_follows_a_rigid_motion_of_all_handles(bar, weights):
    mesh, h = bar
    R = rotation([1.0, 0.5, 0.2], 1.2)
    t = np.array([1.0, 2.0, -0.5])
    T = h.targets @ R.T + t
    rigid = mesh.V @ R.T + t
    lin = Laplacian(rotate=False, weights=weights).prepare(mesh, h).solve(T)
    assert np.abs(lin - rigid).max() > 0.1 * mesh.bbox_diagonal  # the linear form shears the bar
    for it in (0, 3):
        X = Laplacian(weights=weights, iterations=it).prepare(mesh, h).solve(T)
        assert np.abs(X - rigid).max() <= 1e-9 * mesh.bbox_diagonal


def test_groups_too_small_to_turn(bar):
    mesh, h = bar
    # the fixed ring and single-vertex groups: no group turns, so the first solve is the linear one
    groups = np.where(h.groups == 0, 0, 1 + np.arange(h.k) % 8)
    hh = Handles(h.vertex_ids, h.bary, h.targets, None, groups)
    T = twist(h, 1.0)
    X = Laplacian(iterations=0).prepare(mesh, hh).solve(T)
    assert np.abs(X - Laplacian(rotate=False).prepare(mesh, hh).solve(T)).max() <= 1e-9 * mesh.bbox_diagonal


def test_many_groups_share_one_rotation_and_stay_rigid_invariant(bar):
    mesh, h = bar
    hh = Handles(h.vertex_ids, h.bary, h.targets, None, np.arange(h.k))  # more groups than MAX_GROUPS
    T = twist(h, 1.0)
    R = rotation([0.3, 1.0, 0.0], 0.9)
    mesh2 = Mesh(mesh.V @ R.T, mesh.F)
    h2 = Handles(hh.vertex_ids, hh.bary, hh.targets @ R.T, None, hh.groups)
    X = Laplacian(iterations=2).prepare(mesh, hh).solve(T)
    X2 = Laplacian(iterations=2).prepare(mesh2, h2).solve(T @ R.T)
    assert np.abs(X2 - X @ R.T).max() <= 1e-9 * mesh.bbox_diagonal
    assert np.abs(X[hh.indices] - T).max() <= 1e-9 * mesh.bbox_diagonal


def test_initial_guess_continues_the_iteration(bar):
    mesh, h = bar
    T = twist(h, 1.5)
    p = Laplacian(rotate=True, iterations=2).prepare(mesh, h)
    X2 = p.solve(T)
    X4 = p.solve(T, initial=X2)
    ref = Laplacian(rotate=True, iterations=4).prepare(mesh, h).solve(T)
    assert np.abs(X4 - ref).max() <= 1e-9 * mesh.bbox_diagonal
    assert p.info["path"] == "initial"


def test_surface_and_soft_handles(bar):
    mesh, h = bar
    V, F = mesh.V, mesh.F
    fixed = np.flatnonzero(h.groups == 0)
    hs = Handles.from_surface_points(F, [200, 300], [[0.2, 0.3, 0.5], [0.6, 0.2, 0.2]], np.zeros((2, 3)))
    hh = Handles(np.r_[h.vertex_ids[fixed], hs.vertex_ids], np.r_[h.bary[fixed], hs.bary], np.zeros((18, 3)))
    T = hh.points(V)
    T[16:] += [[0.5, 0.0, 0.2], [-0.3, 0.4, 0.0]]
    for rotate in (False, True):
        X = Laplacian(rotate=rotate).prepare(mesh, hh).solve(T)
        assert np.abs(hh.points(X) - T).max() <= 1e-9 * mesh.bbox_diagonal
    errs = [
        np.abs(hh.points(Laplacian().prepare(mesh, hh.with_weights(np.full(18, w))).solve(T)) - T).max()
        for w in (0.1, 10.0, 1e3)
    ]
    assert errs[0] > errs[1] > errs[2]


def test_bad_parameters(bar):
    mesh, h = bar
    with pytest.raises(PluginError, match="weights"):
        Laplacian(weights="mean-value").prepare(mesh, h)
    with pytest.raises(PluginError, match="iterations"):
        Laplacian(iterations=-1).prepare(mesh, h)
    with pytest.raises(PluginError, match="rotate"):
        Laplacian(rotate="yes").prepare(mesh, h)
    with pytest.raises(PluginError, match="rotations"):
        Laplacian(rotations="slerp").prepare(mesh, h)


def bend(h: Handles, angle: float) -> np.ndarray:
    """The dragged ring turned about an axis across the bar and moved (a bend), the fixed ring kept."""
    T = h.targets.copy()
    top = h.groups == 1
    c = T[top].mean(axis=0)
    T[top] = (T[top] - c) @ rotation([1.0, 0.3, 0.0], angle).T + c + [0.8, 0.0, -0.5]
    return T


def general(p):
    """The same prepared deformation with its rigid-group responses dropped (the factor path)."""
    p._resp = None
    return p


@pytest.mark.parametrize("iterations", [0, 1])
@pytest.mark.parametrize("weights", ["cotangent", "uniform"])
@pytest.mark.parametrize("targets", ["twist", "bend"])
def test_blend_fast_path_equals_the_general_path(bar, weights, iterations, targets):
    mesh, h = bar
    T = twist(h, 0.8, (0.3, 0.1, 0.0)) if targets == "twist" else bend(h, 0.7)
    make = Laplacian(weights=weights, iterations=iterations, rotations="blend")
    p = make.prepare(mesh, h)
    X = p.solve(T)
    assert p.info["path"] == "groups"
    q = general(make.prepare(mesh, h))
    ref = q.solve(T)
    assert q.info["path"] == "factor"
    assert np.abs(X - ref).max() <= 1e-9 * mesh.bbox_diagonal
    assert np.abs(X[h.indices] - T).max() <= 1e-9 * mesh.bbox_diagonal
    assert q.info["energies"][1:] == pytest.approx(p.info["energies"], rel=1e-6, abs=1e-12)


def test_blend_falls_back_on_non_rigid_targets(bar):
    mesh, h = bar
    T = twist(h, 0.8) + 0.01 * np.random.default_rng(3).normal(size=(h.k, 3))
    p = Laplacian(iterations=0, rotations="blend").prepare(mesh, h)
    X = p.solve(T)
    assert p.info["path"] == "factor"
    ref = general(Laplacian(iterations=0, rotations="blend").prepare(mesh, h)).solve(T)
    assert np.abs(X - ref).max() == 0.0
    assert np.abs(X[h.indices] - T).max() <= 1e-9 * mesh.bbox_diagonal


def test_projected_rotations_take_the_fast_path_only_when_groups_turn_alike(bar):
    mesh, h = bar
    make = Laplacian(iterations=0, rotations="project")
    p = make.prepare(mesh, h)
    R = rotation([0.2, 1.0, 0.4], 0.9)
    T = (h.targets - 1.0) @ R.T + [0.5, 0.0, 2.0]  # both groups turn by R
    X = p.solve(T)
    assert p.info["path"] == "groups"
    assert np.abs(X - general(make.prepare(mesh, h)).solve(T)).max() <= 1e-9 * mesh.bbox_diagonal
    assert np.abs(X - ((mesh.V - 1.0) @ R.T + [0.5, 0.0, 2.0])).max() <= 1e-9 * mesh.bbox_diagonal
    T = twist(h, 0.8)
    X = p.solve(T)
    assert p.info["path"] == "factor"
    assert np.abs(X[h.indices] - T).max() <= 1e-9 * mesh.bbox_diagonal


def test_blend_is_close_to_the_projection_for_moderate_turns(bar):
    mesh, h = bar
    T = twist(h, 0.5)  # 29 degrees
    b = Laplacian(iterations=0, rotations="blend").prepare(mesh, h).solve(T)
    pr = Laplacian(iterations=0, rotations="project").prepare(mesh, h).solve(T)
    lin = Laplacian(rotate=False).prepare(mesh, h).solve(T)
    gap = np.abs(b - pr).max()
    assert 1e-6 * mesh.bbox_diagonal < gap < 0.15 * np.abs(lin - pr).max()
    assert delta_length_change(mesh, b, "cotangent") < delta_length_change(mesh, lin, "cotangent")
    # one refit round brings both to nearly the same result
    b1 = Laplacian(iterations=1, rotations="blend").prepare(mesh, h).solve(T)
    p1 = Laplacian(iterations=1, rotations="project").prepare(mesh, h).solve(T)
    assert np.abs(b1 - p1).max() < 0.3 * gap


def test_auto_blends_small_turns_and_projects_large_ones(bar):
    mesh, h = bar
    for angle, path in ((0.4, "groups"), (0.8, "factor")):  # 23 and 46 degrees
        T = twist(h, angle)
        p = Laplacian(iterations=0).prepare(mesh, h)
        X = p.solve(T)
        assert p.info["path"] == path
        ref = Laplacian(iterations=0, rotations="blend" if path == "groups" else "project")
        assert np.abs(X - general(ref.prepare(mesh, h)).solve(T)).max() <= 1e-9 * mesh.bbox_diagonal


def test_response_budget_caps_the_fast_path(bar, monkeypatch):
    import igl_face_plugins.deform_laplacian as mod

    mesh, h = bar
    T = twist(h, 0.4)
    X = Laplacian(iterations=0).prepare(mesh, h).solve(T)
    monkeypatch.setattr(mod, "RESPONSE_BUDGET", 0)
    p = Laplacian(iterations=0).prepare(mesh, h)
    Y = p.solve(T)
    assert p.info["path"] == "factor"
    assert np.abs(X - Y).max() <= 1e-9 * mesh.bbox_diagonal
