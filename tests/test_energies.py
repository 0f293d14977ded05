"""Deformation energies and distortion measures: known values and libigl's conventions."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import scipy.sparse as sp

from igl_face.deform import arap, laplacian, metrics
from igl_face.errors import IglFaceError, MeshError


def grid(n=12):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    rng = np.random.default_rng(0)
    V = np.stack([x.ravel(), y.ravel(), 0.05 * rng.normal(size=n * n)], axis=1)
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            F += [[a, a + n, a + n + 1], [a, a + n + 1, a + 1]]
    return V, np.array(F)


def random_rotation(seed):
    Q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def test_cotangent_weights_and_laplacian_match_libigl():
    V, F = grid()
    C = laplacian.cotangent_weights(V, F)
    assert np.abs(C - igl.cotmatrix_entries(V, F)).max() < 1e-12
    L = laplacian.cotmatrix(V, F)
    assert abs(L - igl.cotmatrix(V, F)).max() < 1e-12
    indptr, indices = laplacian.vertex_adjacency(len(V), F)
    assert np.array_equal(L.indptr, indptr) and np.array_equal(L.indices, indices)


def test_degenerate_face_gets_zero_weight():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 1, 3]])
    C = laplacian.cotangent_weights(V, F)
    assert np.all(C[0] == 0) and np.isfinite(C).all()


@pytest.mark.parametrize("energy", arap.ARAP_ENERGIES)
def test_arap_energy_zero_for_rigid_motion_and_total_weight(energy):
    V, F = grid()
    R = random_rotation(1)
    assert abs(arap.arap_energy(V, V @ R.T + [1.0, 2.0, 3.0], F, energy)) < 1e-12
    terms = arap.arap_terms(V, F, energy)
    # every edge carries its full cotangent weight, so the quadratic part is tr(U^T (-L) U)
    L = laplacian.cotmatrix(V, F)
    U = np.random.default_rng(2).normal(size=V.shape)
    d = U[terms.source] - U[terms.dest]
    assert np.einsum("t,ti,ti->", terms.weight, d, d) == pytest.approx(-np.sum(U * (L @ U)), rel=1e-12)
    assert terms.n_rotations == (len(F) if energy == "elements" else len(V))


@pytest.mark.parametrize("energy", ["spokes-and-rims", "elements"])
def test_arap_energy_of_uniform_scaling(energy):
    """Scaling by s: best rotations are the identity, energy (s-1)^2 tr(V^T (-L) V)."""
    V, F = grid()
    s = 1.3
    rest = -np.sum(V * (laplacian.cotmatrix(V, F) @ V))
    assert arap.arap_energy(V, s * V, F, energy) == pytest.approx((s - 1) ** 2 * rest, rel=1e-10)


def test_arap_energy_is_rotation_invariant_and_positive_for_bending():
    V, F = grid()
    W = V.copy()
    W[:, 2] += 0.5 * (V[:, 0] - 0.5) ** 2
    R = random_rotation(4)
    for energy in arap.ARAP_ENERGIES:
        e = arap.arap_energy(V, W, F, energy)
        assert e == pytest.approx(arap.arap_energy(V, W @ R.T - 2.0, F, energy), rel=1e-10)
    assert arap.arap_energy(V, W, F, "spokes-and-rims") > 0
    assert arap.arap_energy(V, W, F, "elements") > 0


def test_covariances_and_rhs_are_adjoint():
    """tr(P^T covariances(A, U)) == tr(U^T rotation_rhs(A^T, P)): one matrix, both steps."""
    V, F = grid(6)
    rng = np.random.default_rng(5)
    for energy in arap.ARAP_ENERGIES:
        A = arap.covariance_scatter(V, arap.arap_terms(V, F, energy))
        U = rng.normal(size=V.shape)
        P = rng.normal(size=(A.shape[0] // 3, 3, 3))
        lhs = np.einsum("rij,rij->", P, arap.covariances(A, U))
        rhs = np.einsum("ij,ij->", U, arap.rotation_rhs(sp_t(A), P))
        assert lhs == pytest.approx(rhs, rel=1e-12)


def sp_t(A):
    return A.T.tocsr()


def test_dirichlet_energy():
    V, F = grid()
    assert abs(metrics.dirichlet_energy(V, V + np.array([1.0, -2.0, 0.5]), F)) < 1e-12
    # a linear field D = V G has energy 1/2 sum_faces area |G|^2 on a flat mesh
    Vf = V.copy()
    Vf[:, 2] = 0
    G = np.array([[0.3, 0, 0], [0, -0.2, 0.1], [0, 0, 0]])
    area = metrics.face_areas(Vf, F).sum()
    expect = 0.5 * area * np.sum(G[:2] ** 2)
    assert metrics.dirichlet_energy(Vf, Vf + Vf @ G, F) == pytest.approx(expect, rel=1e-10)


def test_area_change_and_displacement():
    V, F = grid()
    assert metrics.area_change(V, 2 * V, F) == pytest.approx(3.0)
    assert metrics.area_change(V, V @ random_rotation(7).T, F) == pytest.approx(0.0, abs=1e-12)
    W = V.copy()
    W[:, 0] *= 1.1
    assert metrics.max_face_area_change(V, W, F) > metrics.area_change(V, W, F) - 1e-12
    assert metrics.max_displacement(V, V + np.array([0.0, 3.0, 4.0])) == pytest.approx(5.0)


def test_errors():
    V, F = grid(4)
    with pytest.raises(MeshError):
        arap.arap_energy(V, V[:-1], F)
    with pytest.raises(IglFaceError):
        arap.arap_energy(V, V, F, energy="rims")
    with pytest.raises(MeshError):
        metrics.max_displacement(V, V[:, :2])
    with pytest.raises(MeshError):
        metrics.area_change(np.zeros_like(V), V, F)


@pytest.mark.parametrize("energy", arap.ARAP_ENERGIES)
def test_compiled_scatter_is_the_term_scatter(energy):
    from igl_face.deform.rotations import fit_rotations, fit_rotations_sparse, scatter_rotations

    V, F = grid(7)
    A = arap.covariance_scatter(V, arap.arap_terms(V, F, energy))
    sc = arap.arap_scatter(V, F, energy)
    assert sc.n_rotations == A.shape[0] // 3
    assert abs(sc.matrix() - A).max() < 1e-15
    rng = np.random.default_rng(6)
    U = rng.normal(size=V.shape)
    S = arap.covariances(A, U)
    P = np.empty_like(S)
    tr = fit_rotations_sparse(sc.indptr, sc.indices, sc.data, U, P)
    assert np.abs(P - fit_rotations(S)).max() < 1e-10  # random covariances: some ill-conditioned
    assert tr == pytest.approx(np.einsum("rij,rij->", P, S), rel=1e-12)
    out = np.empty_like(U)
    scatter_rotations(sc.t_indptr, sc.t_indices, sc.t_data, P, out, 2.0)
    assert np.abs(out - 2.0 * arap.rotation_rhs(sp_t(A), P)).max() < 1e-13


def test_laplacian_form():
    V, F = grid()
    L = laplacian.cotmatrix(V, F)
    U = np.random.default_rng(8).normal(size=V.shape)
    assert laplacian.laplacian_form(L, U) == pytest.approx(-np.sum(U * (L @ U)), rel=1e-12)
    big = sp.block_diag([L] * 200, format="csr")  # above the parallel threshold
    UU = np.tile(U, (200, 1))
    assert laplacian.laplacian_form(big, UU) == pytest.approx(200 * laplacian.laplacian_form(L, U), rel=1e-12)
