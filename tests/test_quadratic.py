"""ConstrainedQuadratic against a direct KKT solve, for vertex, surface and soft handles."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from igl_face import DeformError, HandleError, Handles
from igl_face.deform.quadratic import CholeskyFactor, ConstrainedQuadratic, unconstrained_components


def grid(nx=12, ny=10):
    x, y = np.meshgrid(np.linspace(0, 1, nx), np.linspace(0, 0.8, ny))
    V = np.c_[x.ravel(), y.ravel(), 0.1 * np.sin(3 * x.ravel()) * y.ravel()]
    i = np.arange(nx - 1)[None, :] + nx * np.arange(ny - 1)[:, None]
    i = i.ravel()
    F = np.r_[np.c_[i, i + 1, i + nx], np.c_[i + 1, i + nx + 1, i + nx]]
    return V, F


@pytest.fixture(scope="module")
def mesh():
    V, F = grid()
    L = -igl.cotmatrix(V, F)
    return V, F, sp.csr_matrix(L)


def kkt(Q, C, T, B=None):
    n, _k = Q.shape[0], C.shape[0]
    A = sp.bmat([[Q, C.T], [C, None]], format="csc")
    B = np.zeros((n, T.shape[1])) if B is None else B
    return spla.spsolve(A, np.vstack([B, T]))[:n]


def test_vertex_handles_match_kkt(mesh):
    V, _F, Q = mesh
    rng = np.random.default_rng(0)
    idx = rng.choice(len(V), 15, replace=False)
    h = Handles.from_vertices(idx, V[idx] + rng.normal(size=(15, 3)) * 0.1)
    B = rng.normal(size=V.shape) * 0.01
    cq = ConstrainedQuadratic(Q, h, len(V))
    x = cq.solve(h.targets, B)
    ref = kkt(Q, h.constraint_matrix(len(V)), h.targets, B)
    assert np.abs(x - ref).max() < 1e-10
    assert np.abs(x[idx] - h.targets).max() == 0


def test_surface_handles_match_kkt_and_are_met(mesh):
    V, F, Q = mesh
    rng = np.random.default_rng(1)
    faces = rng.choice(len(F), 6, replace=False)
    bary = rng.dirichlet([1, 1, 1], size=6)
    fixed = np.arange(0, 12)  # one border row, some shared with no surface handle
    hs = Handles.from_surface_points(F, faces, bary, rng.normal(size=(6, 3)))
    hv = Handles.from_vertices(fixed, V[fixed])
    h = Handles(np.r_[hv.vertex_ids, hs.vertex_ids], np.r_[hv.bary, hs.bary], np.r_[hv.targets, hs.targets])
    C = h.constraint_matrix(len(V))
    cq = ConstrainedQuadratic(Q, h, len(V))
    x = cq.solve(h.targets)
    assert np.abs(C @ x - h.targets).max() < 1e-12
    assert np.abs(x - kkt(Q, C, h.targets)).max() < 1e-9


def test_adjacent_surface_handles_sharing_vertices(mesh):
    V, F, Q = mesh
    # two points on the same face and one on a neighbour: dependents must be distinct
    f = 30
    h = Handles.from_surface_points(
        F, [f, f, f + 1], [[0.5, 0.3, 0.2], [0.2, 0.5, 0.3], [0.4, 0.4, 0.2]],
        V[F[[f, f, f + 1]]].mean(axis=1) + 0.05,
    )
    C = h.constraint_matrix(len(V))
    x = ConstrainedQuadratic(Q, h, len(V)).solve(h.targets)
    assert np.abs(C @ x - h.targets).max() < 1e-12
    assert np.abs(x - kkt(Q, C, h.targets)).max() < 1e-9


def test_soft_handles(mesh):
    V, _F, Q = mesh
    rng = np.random.default_rng(2)
    idx = rng.choice(len(V), 10, replace=False)
    w = rng.uniform(0.5, 2, 10)
    h = Handles.from_vertices(idx, V[idx] + 0.1, weights=w)
    B = rng.normal(size=V.shape) * 0.01
    x = ConstrainedQuadratic(Q, h, len(V)).solve(h.targets, B)
    C = h.constraint_matrix(len(V))
    A = Q + 2 * C.T @ sp.diags(w) @ C
    ref = spla.spsolve(sp.csc_matrix(A), B + 2 * C.T @ (w[:, None] * h.targets))
    assert np.abs(x - ref).max() < 1e-9
    # stronger weights pull closer
    err = []
    for s in (1, 10, 100):
        xs = ConstrainedQuadratic(Q, h.with_weights(w * s), len(V)).solve(h.targets)
        err.append(np.abs(xs[idx] - h.targets).max())
    assert err[0] > err[1] > err[2]


def test_coupled_form_equals_shared_form(mesh):
    V, _F, Q = mesh
    idx = np.array([0, 5, 60, 119])
    h = Handles.from_vertices(idx, V[idx] + [0.1, -0.2, 0.3])
    Q3 = sp.kron(Q, sp.eye(3))
    a = ConstrainedQuadratic(Q, h, len(V)).solve(h.targets)
    b = ConstrainedQuadratic(Q3, h, len(V)).solve(h.targets)
    assert np.abs(a - b).max() < 1e-11


@pytest.mark.parametrize("coupled", [False, True])
def test_rigid_group_fast_path(mesh, coupled):
    V, _F, Q = mesh
    if coupled:
        Q = sp.kron(Q, sp.eye(3)) + sp.kron(sp.eye(len(V)), sp.csr_matrix(np.ones((3, 3)) * 0.01))
    idx = np.r_[np.arange(0, 12), np.arange(108, 120)]
    groups = np.r_[np.zeros(12, int), np.ones(12, int)]
    h = Handles.at_rest(V, idx, groups=groups)
    B = np.random.default_rng(3).normal(size=V.shape) * 0.01
    fast = ConstrainedQuadratic(Q, h, len(V), B=B, reference=h.targets)
    slow = ConstrainedQuadratic(Q, h, len(V), B=B)
    assert fast.has_fast_path and not slow.has_fast_path
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T = h.targets.copy()
    T[12:] = T[12:] @ R.T + [0.3, 0.1, -0.2]
    assert fast.moves_groups_affinely(T) and not slow.moves_groups_affinely(T)
    x = fast.solve(T)
    assert fast.last_path == "groups"
    assert np.abs(x - slow.solve(T)).max() < 1e-10
    T[13] += 0.01  # no longer affine: falls back to the factorisation
    assert not fast.moves_groups_affinely(T)
    x = fast.solve(T)
    assert fast.last_path == "factor"
    assert np.abs(x - slow.solve(T)).max() < 1e-12


def test_over_determined_surface_handle(mesh):
    V, F, Q = mesh
    f = F[20]
    h = Handles(
        np.r_[np.repeat(f[:, None], 3, 1), f[None]], np.r_[np.tile([1.0, 0, 0], (3, 1)), [[0.3, 0.3, 0.4]]],
        np.zeros((4, 3)),
    )
    with pytest.raises(HandleError, match="over-determined"):
        ConstrainedQuadratic(Q, h, len(V))


def test_conflicting_vertex_constraints(mesh):
    V, F, Q = mesh
    f = F[20]
    # a surface point with all its weight on one vertex is a second constraint on that vertex
    h = Handles(np.array([[f[1]] * 3, f]), np.array([[1.0, 0, 0], [0, 1.0, 0]]), np.zeros((2, 3)))
    with pytest.raises(HandleError, match="constrained twice"):
        ConstrainedQuadratic(Q, h, len(V))


def test_not_positive_definite():
    A = sp.csr_matrix(np.diag([1.0, -1.0, 2.0]))
    with pytest.raises(DeformError, match="positive definite"):
        CholeskyFactor(A)


def test_unconstrained_components(mesh):
    V, _F, Q = mesh
    n = len(V)
    Q2 = sp.block_diag([Q, Q]).tocsr()
    c = np.zeros(2 * n, bool)
    c[3] = True
    assert unconstrained_components(Q2, c).tolist() == [n]
    c[n + 7] = True
    assert unconstrained_components(Q2, c).size == 0


def test_no_free_unknowns_left():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    Q = sp.csr_matrix(-igl.cotmatrix(V, np.array([[0, 1, 2]])))
    h = Handles(
        np.array([[0, 0, 0], [1, 1, 1], [0, 1, 2]]), np.array([[1.0, 0, 0], [1, 0, 0], [0.2, 0.3, 0.5]]),
        np.array([[0.0, 0, 0], [1, 0, 0], [0.3, 0.3, 0.3]]),
    )
    x = ConstrainedQuadratic(Q, h, 3).solve(h.targets)
    assert np.abs(h.constraint_matrix(3) @ x - h.targets).max() < 1e-15
