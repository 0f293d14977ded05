"""Biharmonic (k-harmonic) deformer: libigl's igl.harmonic on displacements, handles, errors."""

from __future__ import annotations

import itertools

import igl
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from conftest import data_path
from igl_face_plugins.deform_biharmonic import Biharmonic

import igl_face as ig
from igl_face import DeformError, Handles, Mesh, PluginError, registry
from igl_face.deform.laplacian import cotangent_operators, kharmonic_operator
from igl_face.testing import check_plugin
from igl_face.testing import deformer as testing_deformer
from igl_face.testing.deformer import tube


def rotation(axis, angle):
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture(scope="module")
def knight():
    mesh = ig.load_mesh(data_path("meshes/decimated-knight.off"))
    sel = Handles.load(data_path("meshes/decimated-knight-selection.dmat"), mesh.V, mesh.F)
    return mesh, sel


def rigid_group_targets(h: Handles) -> np.ndarray:
    T = h.targets.copy()
    for g in np.unique(h.groups):
        if g == 0:
            continue
        s = h.groups == g
        c = T[s].mean(axis=0)
        T[s] = (T[s] - c) @ rotation([0.2, 1.0, 0.1 * g], 0.6 * g).T + c + [0.05 * g, 0.1, -0.02]
    return T


@pytest.mark.parametrize("k", [1, 2, 3])
def test_matches_igl_harmonic_on_knight(knight, k):
    mesh, h = knight
    diag = mesh.bbox_diagonal
    b = h.indices
    p = Biharmonic(k=k).prepare(mesh, h)
    rng = np.random.default_rng(k)
    for T in (rigid_group_targets(h), h.targets + rng.normal(size=h.targets.shape) * 0.03 * diag):
        X = p.solve(T)
        ref = mesh.V + igl.harmonic(mesh.V, mesh.F, b, T - mesh.V[b], k)
        assert np.abs(X - ref).max() <= 1e-6 * diag
        assert np.abs(X[b] - T).max() <= 1e-9 * diag


def test_rigid_groups_use_the_precomputed_responses(knight):
    mesh, h = knight
    p = Biharmonic().prepare(mesh, h)
    T = rigid_group_targets(h)
    X = p.solve(T)
    assert p.info["path"] == "groups"
    T2 = T.copy()
    T2[3] += 1e-3  # one handle off its group's rigid motion
    X2 = p.solve(T2)
    assert p.info["path"] == "factor"
    ref = mesh.V + igl.harmonic(mesh.V, mesh.F, h.indices, T2 - mesh.V[h.indices], 2)
    assert np.abs(X2 - ref).max() <= 1e-6 * mesh.bbox_diagonal
    assert np.abs(X - X2).max() > 0


@pytest.mark.parametrize("k", [1, 2, 3])
def test_matches_igl_harmonic_on_generated_mesh(k):
    V, F = tube(16, 12)
    mesh = Mesh(V, F)
    b = np.r_[np.arange(16), np.arange(len(V) - 16, len(V)), [100, 101]]
    rng = np.random.default_rng(0)
    T = V[b] + rng.normal(size=(len(b), 3)) * 0.2
    X = registry.create("deformer", "biharmonic", k=k).deform(mesh, Handles.from_vertices(b, T))
    ref = V + igl.harmonic(V, F, b, T - V[b], k)
    assert np.abs(X - ref).max() <= 1e-6 * mesh.bbox_diagonal


def test_operator_is_libigl_discretisation():
    V, F = tube()
    L, m = cotangent_operators(Mesh(V, F))
    M = igl.massmatrix(V, F)  # libigl's default for triangles
    assert np.allclose(m, M.diagonal(), rtol=1e-14)
    Q = kharmonic_operator(L, m, 2)
    assert abs(Q - L @ sp.diags(1 / M.diagonal()) @ L).max() < 1e-10 * abs(Q).max()


def test_surface_handles_move_that_point():
    V, F = tube()
    mesh = Mesh(V, F)
    rng = np.random.default_rng(1)
    fixed = np.arange(12)
    faces = np.array([100, 140, 170])
    bary = rng.dirichlet([1, 1, 1], size=3)
    hs = Handles.from_surface_points(F, faces, bary, np.zeros((3, 3)))
    vertices = np.r_[np.repeat(fixed[:, None], 3, 1), hs.vertex_ids]
    bb = np.r_[np.tile([1.0, 0, 0], (12, 1)), hs.bary]
    h = Handles(vertices, bb, np.zeros((15, 3)))
    T = h.points(V)
    T[12:] += [[0.3, 0, 0], [0, 0.2, 0.1], [-0.1, 0.1, 0.4]]
    X = Biharmonic().prepare(mesh, h).solve(T)
    assert np.abs(h.points(X) - T).max() <= 1e-9 * mesh.bbox_diagonal
    # the constrained minimiser of the biharmonic energy of the displacement (KKT reference)
    L, m = cotangent_operators(mesh)
    Q = kharmonic_operator(L, m, 2)
    C = h.constraint_matrix(len(V))
    A = sp.bmat([[Q, C.T], [C, None]], format="csc")
    D = spla.spsolve(A, np.vstack([np.zeros_like(V), T - C @ V]))[: len(V)]
    assert np.abs(X - (V + D)).max() <= 1e-8 * mesh.bbox_diagonal


def test_soft_handles_tend_to_hard_ones(knight):
    mesh, h = knight
    T = rigid_group_targets(h)
    hard = Biharmonic().prepare(mesh, h).solve(T)
    errs = []
    for w in (1e-2, 1.0, 1e2, 1e6):
        X = Biharmonic().prepare(mesh, h.with_weights(np.full(h.k, w))).solve(T)
        errs.append(np.abs(X - hard).max() / mesh.bbox_diagonal)
    assert all(b < a for a, b in itertools.pairwise(errs))
    assert errs[-1] < 1e-4


def test_bad_parameters_and_meshes():
    V, F = tube()
    h = Handles.at_rest(V, np.arange(12))
    with pytest.raises(PluginError, match="parameter k="):
        Biharmonic(k=4).prepare(Mesh(V, F), h)
    # a second, separate tube without handles
    V2 = np.r_[V, V + np.array([5.0, 0, 0])]
    F2 = np.r_[F, F + len(V)]
    with pytest.raises(DeformError, match="no handle"):
        Biharmonic().prepare(Mesh(V2, F2), h)
    # an unreferenced vertex has no area
    V3 = np.r_[V, [[9.0, 9, 9]]]
    with pytest.raises(DeformError, match="zero area"):
        Biharmonic().prepare(Mesh(V3, F), h)


@pytest.mark.parametrize("name", ["biharmonic", "laplacian"])
def test_conformance(name):
    check_plugin("deformer", name)


class _IgnoresHandles(Biharmonic):
    """A broken deformer: it returns the rest mesh."""

    name = "broken-rest"

    def prepare(self, mesh, handles):
        p = super().prepare(mesh, handles)
        p.solve = lambda targets, initial=None: np.array(mesh.V)
        return p


class _NotRigid(Biharmonic):
    """A broken deformer: it declares rigid invariance but depends on the frame."""

    name = "broken-frame"

    def prepare(self, mesh, handles):
        p = super().prepare(mesh, handles)
        solve = p.solve
        p.solve = lambda targets, initial=None: solve(targets) + 1e-3 * np.sin(mesh.V)
        return p


@pytest.mark.parametrize(
    "cls,check",
    [(_IgnoresHandles, "check_deformer_hard_handles"), (_NotRigid, "check_deformer_rigid_invariance")],
)
def test_checks_catch_broken_deformers(cls, check):
    registry.register(cls)
    try:
        with pytest.raises(AssertionError):
            getattr(testing_deformer, check)("deformer", cls.name)
    finally:
        registry.unregister("deformer", cls.name)
