"""ARAP deformer: agreement with a double-precision reference and with libigl, and its properties."""

from __future__ import annotations

import itertools
import os

import igl
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from conftest import data_path
from igl_face_plugins.deform_arap import MAX_HISTORY, MAX_ITERATIONS, Arap

import igl_face as ig
from igl_face.deform.arap import arap_energy
from igl_face.deform.rotations import fit_rotations, fit_rotations_svd
from igl_face.errors import DeformError, HandleError, PluginError
from igl_face.mesh.samples import NAMES, sample

ENERGIES = ("spokes", "spokes-and-rims", "elements")
IGL_ENERGY = {
    "spokes": igl.ARAP_ENERGY_TYPE_SPOKES,
    "spokes-and-rims": igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS,
    "elements": igl.ARAP_ENERGY_TYPE_ELEMENTS,
}


# ---- set-ups --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def knight():
    """libigl's ARAP tutorial (405): the knight, its selection, the animated handle targets."""
    mesh = ig.load_mesh(data_path("meshes/decimated-knight.off"))
    sel = np.loadtxt(data_path("meshes/decimated-knight-selection.dmat"), skiprows=1).astype(int)
    b = np.flatnonzero(sel >= 0)
    return mesh, b, sel[b]


def tutorial_targets(V, b, groups, t):
    """The tutorial's handle motion at animation time ``t`` (three groups on circles)."""
    mid = 0.5 * (V.max(axis=0) + V.min(axis=0))
    T = V[b].copy()
    a = 2 * np.pi * t
    r0, r1 = 0.25 * mid[0], 0.15 * mid[1]
    m = groups == 0
    T[m, 0] += r0 * np.sin(0.5 * a)
    T[m, 1] -= r0 + r0 * np.cos(np.pi + 0.5 * a)
    m = groups == 1
    T[m, 1] += r1 + r1 * np.cos(np.pi + 0.15 * a)
    T[m, 2] -= r1 * np.sin(0.15 * a)
    m = groups == 2
    T[m, 2] += r1 + r1 * np.cos(np.pi + 0.35 * a)
    T[m, 0] += r1 * np.sin(0.35 * a)
    return T


def bar(nx=24, nt=10, length=4.0, radius=0.5):
    """A closed-side tube along x (open ends), triangulated regularly."""
    x = np.linspace(0, length, nx)
    th = np.linspace(0, 2 * np.pi, nt, endpoint=False)
    X, TH = np.meshgrid(x, th, indexing="ij")
    V = np.stack([X.ravel(), radius * np.cos(TH).ravel(), radius * np.sin(TH).ravel()], axis=1)
    F = []
    for i in range(nx - 1):
        for j in range(nt):
            a, b_ = i * nt + j, i * nt + (j + 1) % nt
            c, d = a + nt, b_ + nt
            F += [[a, b_, d], [a, d, c]]
    return ig.Mesh(V, np.array(F))


def bent_bar():
    mesh = bar()
    V = mesh.V
    left = np.flatnonzero(V[:, 0] < 0.3)
    right = np.flatnonzero(V[:, 0] > V[:, 0].max() - 0.3)
    b = np.concatenate([left, right])
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    T = V[b].copy()
    T[len(left):] = (V[right] - [4.0, 0, 0]) @ R.T + [3.2, 1.5, 0.3]
    return mesh, b, T


# ---- an independent double-precision reference -------------------------------------------------
def reference_arap(V, F, energy, C, T, U0, iterations, weights=None, fit="svd"):
    """Local/global ARAP iterations written out plainly: libigl's weights (cotmatrix_entries), every
    edge term listed per rotation, rotations by numpy's SVD, the global step by scipy's spsolve on
    a KKT system (hard handles ``C U = T``) or on the normal equations (soft, weights ``w``).
    ``fit="igl-single"`` / ``"igl-double"`` fit the rotations with igl.fit_rotations instead, as
    arap_solve does (covariances scaled by their largest entry first)."""
    n, m = len(V), len(F)
    cot = igl.cotmatrix_entries(V, F)
    L = igl.cotmatrix(V, F)
    rot, src, dst, w = [], [], [], []
    for f in range(m):
        for e, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
            s, d, c = F[f, i], F[f, j], cot[f, e]
            owners = {"spokes": [s, d], "spokes-and-rims": list(F[f]), "elements": [f]}[energy]
            for r in owners:
                rot.append(r)
                src.append(s)
                dst.append(d)
                w.append(c / len(owners))
    rot, src, dst, w = map(np.asarray, (rot, src, dst, w))
    nr = m if energy == "elements" else n
    e = V[src] - V[dst]
    Q = (-L).tocsc()
    if weights is None:
        K = sp.bmat([[Q, C.T], [C, None]], format="csc")
    else:
        K = (Q + C.T @ sp.diags(weights) @ C).tocsc()
    U = U0.copy()
    for _ in range(iterations):
        d = U[src] - U[dst]
        S = np.zeros((nr, 3, 3))
        np.add.at(S, rot, w[:, None, None] * e[:, :, None] * d[:, None, :])
        if fit == "svd":
            u, _, vt = np.linalg.svd(S)
            u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]
            P = u @ vt
        else:
            stack = S.transpose(1, 0, 2).reshape(3 * nr, 3)
            R = igl.fit_rotations(stack / np.abs(stack).max(), fit == "igl-single")
            P = R.reshape(3, nr, 3).transpose(1, 2, 0)  # R block r is P_r^T
        Re = np.einsum("tba,tb->ta", P[rot], e)
        B = np.zeros((n, 3))
        np.add.at(B, src, w[:, None] * Re)
        np.add.at(B, dst, -w[:, None] * Re)
        if weights is None:
            U = spla.spsolve(K, np.vstack([B, T]))[:n]
        else:
            U = spla.spsolve(K, B + C.T @ (weights[:, None] * T))
    return U


def plain(**params):
    """The plain local/global iteration, a fixed number of iterations (libigl's arap_solve)."""
    return Arap(acceleration="none", energy_tolerance=None, **params)


def start(V, b, T):
    U = V.copy()
    U[b] = T
    return U


def libigl_arap(V, F, b, T, energy, iterations):
    data = igl.ARAPData()
    data.energy = IGL_ENERGY[energy]
    data.max_iter = iterations
    igl.arap_precomputation(V, F, 3, b.astype(np.int32), data)
    return igl.arap_solve(T, data, V.copy())


def rel(a, b, mesh):
    return float(np.abs(a - b).max() / mesh.bbox_diagonal)


# ---- agreement --------------------------------------------------------------------------------
@pytest.mark.parametrize("energy", ENERGIES)
@pytest.mark.parametrize("t", [0.5, 1.0])
def test_knight_matches_double_reference(knight, energy, t):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, t)
    h = ig.Handles.from_vertices(b, T, groups=g)
    U = plain(energy=energy, iterations=10).prepare(mesh, h).solve(T)
    Ur = reference_arap(mesh.V, mesh.F, energy, h.constraint_matrix(mesh.n_vertices), T,
                        start(mesh.V, b, T), 10)
    assert rel(U, Ur, mesh) < 1e-9
    assert rel(U[b], T, mesh) < 1e-9


@pytest.mark.parametrize("energy", ENERGIES)
def test_bar_matches_double_reference_and_libigl(energy):
    mesh, b, T = bent_bar()
    h = ig.Handles.from_vertices(b, T)
    U = plain(energy=energy, iterations=10).prepare(mesh, h).solve(T)
    Ur = reference_arap(mesh.V, mesh.F, energy, h.constraint_matrix(mesh.n_vertices), T,
                        start(mesh.V, b, T), 10)
    assert rel(U, Ur, mesh) < 1e-9
    assert rel(U, libigl_arap(mesh.V, mesh.F, b, T, energy, 10), mesh) < 2e-5


@pytest.mark.parametrize("t", [0.5, 2.0])
def test_knight_matches_libigl_default_energy(knight, t):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, t)
    U = plain(iterations=10).prepare(mesh, ig.Handles.from_vertices(b, T)).solve(T)
    assert rel(U, libigl_arap(mesh.V, mesh.F, b, T, "spokes-and-rims", 10), mesh) < 2e-5


@pytest.mark.parametrize("energy", ENERGIES)
def test_libigl_differs_only_by_its_single_precision_rotations(knight, energy):
    """libigl's loop with its own double-precision fit is ours; with its float fit it is arap_solve.

    On the knight at t=1 libigl's single-precision fit moves the result by up to ~1e-4 of the
    bounding-box diagonal (spokes), more than the 2e-5 seen on smoother cases.
    """
    mesh, b, g = knight
    V, F = mesh.V, mesh.F
    T = tutorial_targets(V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    U = plain(energy=energy, iterations=10).prepare(mesh, h).solve(T)
    C = h.constraint_matrix(mesh.n_vertices)
    U0 = start(V, b, T)
    assert rel(U, reference_arap(V, F, energy, C, T, U0, 10, fit="igl-double"), mesh) < 1e-9
    Ul = libigl_arap(V, F, b, T, energy, 10)
    assert rel(Ul, reference_arap(V, F, energy, C, T, U0, 10, fit="igl-single"), mesh) < 1e-8
    assert rel(U, Ul, mesh) < 2e-4


def test_svd_rotation_fit_path_agrees(knight):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    U1 = plain(rotation_fit="horn").prepare(mesh, h).solve(T)
    U2 = plain(rotation_fit="svd").prepare(mesh, h).solve(T)
    assert rel(U1, U2, mesh) < 1e-11


# ---- properties -------------------------------------------------------------------------------
@pytest.mark.parametrize("energy", ENERGIES)
def test_energy_never_increases(knight, energy):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    p = plain(energy=energy, iterations=30).prepare(mesh, ig.Handles.from_vertices(b, T))
    p.solve(T)
    e = np.array([p.info["initial_energy"], *p.info["energies"]])
    assert len(e) == 31 and p.info["iterations"] == 30
    assert np.all(np.diff(e) <= 1e-12 * np.abs(e).max())
    assert e[-1] < e[1]


def test_reported_energy_is_the_arap_energy(knight):
    from igl_face.deform.arap import arap_energy

    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    for energy in ENERGIES:
        p = plain(energy=energy, iterations=4).prepare(mesh, ig.Handles.from_vertices(b, T))
        U = p.solve(T)
        assert p.info["energies"][-1] == pytest.approx(arap_energy(mesh.V, U, mesh.F, energy), rel=1e-9)


@pytest.mark.parametrize("energy", ENERGIES)
def test_energy_summed_term_by_term(knight, energy):
    """arap_energy_terms with the best rotations is arap_energy, and stays accurate near rigid."""
    from igl_face.deform.arap import arap_energy_terms, arap_terms, covariance_scatter, covariances
    from igl_face.deform.laplacian import cotangent_weights

    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 0.5)
    p = plain(energy=energy, iterations=3).prepare(mesh, ig.Handles.from_vertices(b, T))
    U = p.solve(T)
    A = covariance_scatter(mesh.V, arap_terms(mesh.V, mesh.F, energy))
    P = fit_rotations(covariances(A, U))
    C = cotangent_weights(mesh.V, mesh.F)
    assert arap_energy_terms(mesh.V, mesh.F, C, energy, U, P) == pytest.approx(
        arap_energy(mesh.V, U, mesh.F, energy), rel=1e-12)
    th = 0.3
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    moved = mesh.V @ R.T + 1e3  # far from the origin: the expanded form would lose digits
    P[:] = R.T  # the rigid motion's rotation (R e = P^T e) for every term: each residual is ~1e-13
    assert 0 <= arap_energy_terms(mesh.V, mesh.F, C, energy, moved, P) < 1e-22


def test_warm_start_continues_the_iteration(knight):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    p5 = plain(iterations=5).prepare(mesh, h)
    U5 = p5.solve(T)
    e5 = p5.info["energies"][-1]
    U55 = p5.solve(T, initial=U5)
    assert p5.info["initial_energy"] == pytest.approx(e5, rel=1e-12)
    assert p5.info["energies"][-1] <= e5
    p10 = plain(iterations=10).prepare(mesh, h)
    assert rel(U55, p10.solve(T), mesh) < 1e-10


def test_drag_loop_from_previous_result(knight):
    """Dragging: each frame starts from the last one and stays on its handles."""
    mesh, b, g = knight
    p = plain(iterations=3).prepare(mesh, ig.Handles.from_vertices(b, mesh.V[b]))
    U = mesh.V
    for t in np.linspace(0.0, 1.0, 6)[1:]:
        T = tutorial_targets(mesh.V, b, g, t)
        U_prev = U
        U = p.solve(T, initial=U_prev)
        assert rel(U[b], T, mesh) < 1e-9
        cold = plain(iterations=3).prepare(mesh, ig.Handles.from_vertices(b, T))
        cold.solve(T)
        assert p.info["energies"][-1] <= cold.info["energies"][-1] * (1 + 1e-9)


def test_tolerance_stops_early_and_reports(knight):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 0.5)
    h = ig.Handles.from_vertices(b, T)
    p = plain(iterations=500, tolerance=1e-5).prepare(mesh, h)
    p.solve(T)
    info = p.info
    assert info["converged"] and info["iterations"] < 500 and info["max_change"] < 1e-5
    assert len(info["energies"]) == info["iterations"]
    q = plain(iterations=2, tolerance=1e-14).prepare(mesh, h)
    q.solve(T)
    assert not q.info["converged"] and q.info["iterations"] == 2


def test_rigid_invariance():
    mesh, b, T = bent_bar()
    rng = np.random.default_rng(3)
    Qm, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Qm *= np.sign(np.linalg.det(Qm))
    shift = np.array([1.0, -2.0, 0.5])
    U = plain(iterations=5).prepare(mesh, ig.Handles.from_vertices(b, T)).solve(T)
    moved = ig.Mesh(mesh.V @ Qm.T + shift, mesh.F)
    T2 = T @ Qm.T + shift
    U2 = plain(iterations=5).prepare(moved, ig.Handles.from_vertices(b, T2)).solve(T2)
    assert rel(U2, U @ Qm.T + shift, mesh) < 1e-9


def test_rigid_motion_is_a_fixed_point(knight):
    """Handles moved rigidly: the rigidly moved mesh is a solution (zero energy), and stays one."""
    mesh, b, _ = knight
    th = 0.4
    R = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    moved = mesh.V @ R.T + 0.3
    T = moved[b]
    p = plain(iterations=3).prepare(mesh, ig.Handles.from_vertices(b, T))
    U = p.solve(T, initial=moved)
    assert rel(U, moved, mesh) < 1e-9
    scale = -np.einsum("ij,ij->", mesh.V, igl.cotmatrix(mesh.V, mesh.F) @ mesh.V)  # the rest |grad|^2
    assert abs(p.info["energies"][-1]) < 1e-12 * scale
    cold = plain(iterations=3).prepare(mesh, ig.Handles.from_vertices(b, T))
    cold.solve(T)
    e = cold.info["energies"]
    assert e[-1] < e[0] and e[-1] > 0


# ---- soft and surface handles -------------------------------------------------------------------
def test_soft_handles_match_reference_and_tend_to_hard(knight):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 0.5)
    w = np.linspace(0.5, 2.0, len(b))
    h = ig.Handles.from_vertices(b, T, weights=w)
    p = plain(iterations=8).prepare(mesh, h)
    U = p.solve(T)
    Ur = reference_arap(mesh.V, mesh.F, "spokes-and-rims", h.constraint_matrix(mesh.n_vertices), T,
                        start(mesh.V, b, T), 8, weights=w)
    assert rel(U, Ur, mesh) < 1e-9
    e = np.array([p.info["initial_energy"], *p.info["energies"]])
    assert np.all(np.diff(e) <= 1e-12 * np.abs(e).max())
    assert rel(U[b], T, mesh) > 1e-4  # soft: not met exactly
    hard = plain(iterations=8).prepare(mesh, ig.Handles.from_vertices(b, T)).solve(T)
    stiff = plain(iterations=8).prepare(mesh, h.with_weights(np.full(len(b), 1e8))).solve(T)
    assert rel(stiff, hard, mesh) < 1e-5


def surface_handles_case():
    """The bent bar held by surface points: end faces following the ends, three middle points lifted."""
    mesh, b, T = bent_bar()
    rng = np.random.default_rng(0)
    V, F = mesh.V, mesh.F
    ends = np.flatnonzero(np.isin(F, b).all(axis=1))[::2]
    mid_faces = np.flatnonzero((V[F].mean(axis=1)[:, 0] > 1.5) & (V[F].mean(axis=1)[:, 0] < 2.5))[:3]
    fids = np.concatenate([ends, mid_faces])
    bary = rng.dirichlet(np.ones(3), size=len(fids))
    hs = ig.Handles.from_surface_points(F, fids, bary, np.zeros((len(fids), 3)))
    pts = hs.points(V)
    # the end faces follow their vertices' motion; the middle points lift by 0.4
    Vt = V.copy()
    Vt[b] = T
    targets = ig.Handles.from_surface_points(F, fids, bary, np.zeros((len(fids), 3))).points(Vt)
    targets[len(ends):] = pts[len(ends):] + np.array([0.0, 0.4, 0.0])
    return mesh, hs.with_targets(targets), targets


def test_surface_handles_are_met_and_match_reference():
    mesh, h, targets = surface_handles_case()
    V, F = mesh.V, mesh.F
    p = plain(iterations=6).prepare(mesh, h)
    U = p.solve(targets)
    assert rel(h.points(U), targets, mesh) < 1e-9
    Ur = reference_arap(V, F, "spokes-and-rims", h.constraint_matrix(mesh.n_vertices), targets,
                        p._start(targets)[p._inv], 6)  # its start, in the mesh's vertex order
    assert rel(U, Ur, mesh) < 1e-9
    e = np.array([p.info["initial_energy"], *p.info["energies"]])
    assert np.all(np.diff(e[1:]) <= 1e-12 * np.abs(e).max())


# ---- rotation fit ---------------------------------------------------------------------------------
def _random_rotations(rng, k):
    Q = np.linalg.qr(rng.normal(size=(k, 3, 3)))[0]
    Q *= np.sign(np.linalg.det(Q))[:, None, None]
    return Q


def _is_rotation(P):
    return (np.abs(P @ P.transpose(0, 2, 1) - np.eye(3)).max() < 1e-12
            and np.abs(np.linalg.det(P) - 1).max() < 1e-12)


def test_rotation_fit_matches_svd_on_well_conditioned_matrices():
    rng = np.random.default_rng(1)
    k = 4000
    U, Vt = _random_rotations(rng, k), _random_rotations(rng, k)
    sig = -np.sort(-rng.uniform(0.2, 3.0, size=(k, 3)), axis=1)
    sig[:, 1] = np.maximum(sig[:, 1], sig[:, 2] + 0.1)  # keeps even the reflections well conditioned
    sig[:, 0] = np.maximum(sig[:, 0], sig[:, 1])
    sig[k // 2:, 2] *= -1  # reflections: det < 0
    scale = 10.0 ** rng.uniform(-8, 8, size=k)
    S = scale[:, None, None] * (U * sig[:, None, :]) @ Vt
    P = fit_rotations(S)
    assert _is_rotation(P)
    assert np.abs(P - fit_rotations_svd(S)).max() < 1e-12
    assert np.abs(fit_rotations(S, method="svd") - fit_rotations_svd(S)).max() == 0


def test_rotation_fit_is_optimal_and_valid_on_degenerate_matrices():
    rng = np.random.default_rng(2)
    k = 500
    U, Vt = _random_rotations(rng, k), _random_rotations(rng, k)
    cases = [
        np.array([1.0, 0.5, 0.0]),  # rank 2
        np.array([1.0, 0.0, 0.0]),  # rank 1: not unique
        np.array([1.0, 0.5, -0.5]),  # reflection with sigma2 == sigma3: not unique
        np.array([1.0, 1.0, 1.0]),  # a rotation itself
        np.array([1.0, 1.0, -1.0]),  # an improper rotation
        np.array([1.0, 1e-9, 1e-12]),
    ]
    for sig in cases:
        S = (U * sig) @ Vt
        P = fit_rotations(S)
        assert _is_rotation(P), sig
        Q = fit_rotations_svd(S)
        best = np.einsum("rij,rij->r", Q, S)
        got = np.einsum("rij,rij->r", P, S)
        assert np.all(got >= best - 1e-12), sig
    S = np.zeros((3, 3, 3))
    S[1] = np.nan
    S[2, 0, 0] = 1.0
    P = fit_rotations(S)
    assert np.allclose(P[0], np.eye(3)) and np.allclose(P[1], np.eye(3)) and _is_rotation(P[[0, 2]])
    rank2 = np.zeros((200, 3, 3))
    rank2[:, :2, :2] = rng.normal(size=(200, 2, 2))  # planar covariances, as of a flat neighbourhood
    gap = np.linalg.svd(rank2)[1][:, 1]
    keep = gap > 0.05
    assert np.abs(fit_rotations(rank2)[keep] - fit_rotations_svd(rank2)[keep]).max() < 1e-12


def test_parallel_kernels_agree_with_serial(knight, monkeypatch):
    """The threaded kernels (used on large meshes with enough cores) give the serial results."""
    from igl_face.deform import chunks, laplacian, rotations

    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    serial = plain(iterations=4).prepare(mesh, h).solve(T)
    monkeypatch.setattr(chunks, "PARALLEL_THRESHOLD", 1)
    monkeypatch.setattr(chunks, "PARALLEL_MIN_THREADS", 1)
    assert rotations.use_parallel(2)
    parallel = plain(iterations=4).prepare(mesh, h).solve(T)
    assert rel(parallel, serial, mesh) < 1e-12
    rng = np.random.default_rng(4)
    S = rng.normal(size=(50, 3, 3))
    assert np.abs(fit_rotations(S) - fit_rotations_svd(S)).max() < 1e-10
    L = laplacian.cotmatrix(mesh.V, mesh.F)
    assert laplacian.laplacian_form(L, mesh.V) == pytest.approx(-np.sum(mesh.V * (L @ mesh.V)), rel=1e-12)


@pytest.mark.parametrize("acceleration", ["none", "lbfgs"])
def test_chunked_kernels_give_the_same_bits_shared_or_not(knight, monkeypatch, acceleration):
    """Chunked kernels (two cores): serial or shared with a helper thread, the same result bit for bit."""
    from igl_face.deform import chunks, rotations

    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    monkeypatch.setattr(chunks, "CHUNKED_THRESHOLD", 1)
    monkeypatch.setattr(rotations, "chunked_workers", lambda rows: 1)
    results = []
    for shared in (False, True):
        monkeypatch.setattr(rotations.POLICY, "choose", lambda name, s=shared: s)
        p = Arap(acceleration=acceleration, iterations=20, energy_tolerance=None).prepare(mesh, h)
        results.append((p.solve(T), p.info["energies"]))
    assert np.array_equal(results[0][0], results[1][0]) and results[0][1] == results[1][1]
    serial = plain(iterations=20).prepare(mesh, h).solve(T) if acceleration == "none" else None
    if serial is not None:
        monkeypatch.undo()
        assert rel(plain(iterations=20).prepare(mesh, h).solve(T), results[0][0], mesh) < 1e-12


def test_chunked_kernels_do_not_start_numbas_threading_layer():
    """The chunked kernels run on a Python thread pool: they never start numba's threading layer
    (whose start prints TBB's version warning where the installed TBB is old)."""
    import subprocess
    import sys

    code = (
        "import warnings; warnings.simplefilter('error')\n"
        "import numpy as np, igl_face as ig\n"
        "from numba.np.ufunc import parallel\n"
        "from igl_face.deform import chunks\n"
        "from igl_face_plugins.deform_arap import Arap\n"
        "from igl_face.mesh.samples import sample\n"
        "chunks.CHUNKED_THRESHOLD = 1\n"
        "mesh, h = sample('bar')\n"
        "T = h.points(mesh.V) + 0.1\n"
        "Arap(acceleration='none', iterations=3).prepare(mesh, h).solve(T)\n"
        "assert chunks.chunked_workers(10) >= 0\n"
        "assert not parallel._is_initialized, 'numba threading layer started'\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING_LAYER")}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "TBB" not in run.stderr


def test_chunked_run_takes_over_a_stalled_helpers_chunk(monkeypatch):
    """A helper held back mid-chunk (a busy core) does not hold the caller: the caller computes
    that chunk too (the same bits), and the helper's late write is settled later."""
    import threading
    import time

    from igl_face.deform import chunks

    monkeypatch.setattr(chunks.POLICY, "choose", lambda name: True)
    caller = threading.get_ident()
    release = threading.Event()
    stalled: list[tuple[int, int]] = []

    def kernel(x, out, r0, r1):
        if threading.get_ident() == caller:
            time.sleep(0.005)  # so that the helper surely takes a chunk
        elif not stalled:
            stalled.append((r0, r1))
            release.wait(30)
        out[r0:r1] = 2.0 * x[r0:r1]
        return float(x[r0:r1].sum()), float(r1 - r0)

    x = np.random.default_rng(0).normal(size=1000)
    out = np.zeros(1000)
    bounds = np.linspace(0, 1000, chunks.CHUNKS + 1).astype(np.int64)
    expected = (float(sum(float(x[a:b].sum()) for a, b in itertools.pairwise(bounds))), 1000.0)
    got = chunks.run_chunked(kernel, 1000, (x, out), 1, "stall-test", out, lazy=True)
    assert stalled, "the helper took no chunk"
    assert got == expected and np.array_equal(out, 2.0 * x)
    assert chunks._STRAGGLERS  # the helper is still in its chunk
    release.set()
    chunks.settle()
    assert not chunks._STRAGGLERS and np.array_equal(out, 2.0 * x)


@pytest.mark.parametrize("acceleration", ["none", "lbfgs"])
def test_result_does_not_depend_on_the_vertex_numbering(knight, acceleration):
    """The deformer renumbers vertices internally (locality): a renumbered mesh gives the
    renumbered result, and ``initial`` is read in the caller's numbering."""
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 0.5)
    perm = np.random.default_rng(3).permutation(mesh.n_vertices)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    shuffled = ig.Mesh(mesh.V[perm], inv[mesh.F])
    p = Arap(acceleration=acceleration, iterations=8, energy_tolerance=None)
    U = p.prepare(mesh, ig.Handles.from_vertices(b, T)).solve(T)
    q = p.prepare(shuffled, ig.Handles.from_vertices(inv[b], T))
    assert rel(q.solve(T)[inv], U, mesh) < 1e-10
    assert rel(q.solve(T, initial=U[perm])[inv],
               p.prepare(mesh, ig.Handles.from_vertices(b, T)).solve(T, initial=U), mesh) < 1e-10


def test_chunk_policy_uses_the_faster_way_and_probes():
    from igl_face.deform.chunks import PROBE_EVERY, ChunkPolicy

    pol = ChunkPolicy()
    first = [pol.choose("k") for _ in range(2)]
    assert first == [True, True]  # no shared time yet
    pol.record("k", True, 2.0)
    assert pol.choose("k") is False
    pol.record("k", False, 1.0)
    picks = [pol.choose("k") for _ in range(3 * PROBE_EVERY)]
    assert 1 <= sum(picks) <= 4  # serial is faster: shared only as a probe now and then


def test_rotation_fit_rejects_bad_shapes():
    with pytest.raises(ig.IglFaceError):
        fit_rotations(np.zeros((3, 3)))
    with pytest.raises(ig.IglFaceError):
        fit_rotations(np.zeros((2, 3, 3)), method="qr")


# ---- errors and plugin contract -------------------------------------------------------------------
def test_bad_parameters_and_inputs(knight):
    mesh, b, _ = knight
    h = ig.Handles.at_rest(mesh.V, b)
    for bad in ({"energy": "rims"}, {"iterations": 0}, {"iterations": 2.5}, {"tolerance": -1.0},
                {"rotation_fit": "qr"}, {"iterations": MAX_ITERATIONS + 1}, {"iterations": True},
                {"tolerance": float("nan")}, {"tolerance": float("inf")}, {"tolerance": True},
                {"energy_tolerance": -1e-6}, {"energy_tolerance": float("nan")},
                {"energy_tolerance": float("inf")}, {"energy_tolerance": 0.0}, {"energy_tolerance": "1e-6"},
                {"acceleration": "newton"}, {"history": 0}, {"history": MAX_HISTORY + 1},
                {"history": float("nan")}):
        with pytest.raises(PluginError):
            Arap(**bad).prepare(mesh, h)
    p = Arap().prepare(mesh, h)
    with pytest.raises(HandleError):
        p.solve(np.zeros((len(b) + 1, 3)))
    with pytest.raises(DeformError):
        p.solve(mesh.V[b], initial=np.zeros((3, 3)))
    with pytest.raises(HandleError):
        Arap().prepare(mesh, ig.Handles.from_vertices([0, mesh.n_vertices], np.zeros((2, 3))))


def test_inputs_are_not_modified(knight):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 0.5)
    init = mesh.V.copy()
    T0, init0 = T.copy(), init.copy()
    p = Arap(iterations=2).prepare(mesh, ig.Handles.from_vertices(b, T))
    U = p.solve(T, initial=init)
    assert np.array_equal(T, T0) and np.array_equal(init, init0)
    assert not np.shares_memory(U, init)


def test_registered_with_capabilities():
    cls = ig.registry.get("deformer", "arap")
    assert cls is Arap
    assert {"soft_handles", "surface_handles", "rigid_invariant", "iterative"} <= cls.capabilities
    d = ig.registry.describe("deformer", "arap")
    assert d["params"] == {"energy": "spokes-and-rims", "iterations": 500, "tolerance": None,
                           "energy_tolerance": 1e-9, "rotation_fit": "horn", "acceleration": "lbfgs",
                           "history": 5, "coarse": None}


# ---- accelerated iterations (Anderson, L-BFGS) ------------------------------------------------------
ACCELERATED = ("anderson", "lbfgs")
SETTINGS = [{"acceleration": "none"}, {"acceleration": "anderson"}, {"acceleration": "lbfgs"},
            {"acceleration": "anderson", "history": 1}, {"acceleration": "lbfgs", "energy": "elements"},
            {"acceleration": "anderson", "energy": "spokes", "rotation_fit": "svd"}]


@pytest.fixture(scope="module")
def converged_plain():
    """Each sample's converged shape by a long plain run (displacement per iteration < 1e-11)."""
    out = {}
    for name in NAMES:
        mesh, h = sample(name)
        p = plain(iterations=20000, tolerance=1e-11).prepare(mesh, h)
        U = p.solve(h.targets)
        assert p.info["converged"]
        out[name] = (mesh, h, U)
    return out


@pytest.mark.parametrize("acceleration", ACCELERATED)
@pytest.mark.parametrize("name", NAMES)
def test_accelerated_converges_to_the_plain_shape(converged_plain, name, acceleration):
    mesh, h, Ur = converged_plain[name]
    p = Arap(acceleration=acceleration, iterations=3000, energy_tolerance=None, tolerance=1e-10)
    p = p.prepare(mesh, h)
    U = p.solve(h.targets)
    assert p.info["converged"] and p.info["criterion"] in ("tolerance", "stationary")
    assert rel(U, Ur, mesh) < 1e-6
    assert p.info["iterations"] < 300  # the plain run needs 200 to 3500


@pytest.mark.parametrize("acceleration", ACCELERATED)
@pytest.mark.parametrize("energy", ENERGIES)
def test_accelerated_energy_never_increases(knight, energy, acceleration):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    p = Arap(energy=energy, acceleration=acceleration, iterations=400, energy_tolerance=None).prepare(
        mesh, ig.Handles.from_vertices(b, T))
    p.solve(T)
    e = np.array([p.info["initial_energy"], *p.info["energies"]])
    assert len(e) == p.info["iterations"] + 1
    assert np.all(np.diff(e) <= 0.0)  # no allowance: accepted steps lower the energy, exactly
    q = plain(energy=energy, iterations=len(e) - 1).prepare(mesh, ig.Handles.from_vertices(b, T))
    q.solve(T)
    assert e[-1] <= q.info["energies"][-1]
    assert e[-1] == pytest.approx(arap_energy(mesh.V, p.solve(T), mesh.F, energy), rel=1e-12)


@pytest.mark.parametrize("acceleration", ACCELERATED)
def test_accelerated_is_faster_than_plain(knight, acceleration):
    """Fewer iterations to the same energy than the plain iteration (the point of it)."""
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    q = plain(iterations=400).prepare(mesh, h)
    q.solve(T)
    target = q.info["energies"][-1]
    p = Arap(acceleration=acceleration, iterations=400, energy_tolerance=None).prepare(mesh, h)
    p.solve(T)
    e = np.array(p.info["energies"])
    assert (e <= target).any() and np.argmax(e <= target) < 400 // 3


@pytest.mark.parametrize("acceleration", ACCELERATED)
def test_accelerated_meets_hard_handles_exactly(acceleration):
    mesh, h = sample("bar")
    U = Arap(acceleration=acceleration, iterations=50).prepare(mesh, h).solve(h.targets)
    assert np.array_equal(U[h.indices], h.targets)  # not only to rounding
    mesh, hs, targets = surface_handles_case()
    p = Arap(acceleration=acceleration, iterations=30).prepare(mesh, hs)
    Us = p.solve(targets)
    assert float(np.abs(hs.points(Us) - targets).max()) < 1e-12 * mesh.bbox_diagonal
    e = np.array(p.info["energies"])
    assert np.all(np.diff(e) <= 0.0) and p.info["iterations"] >= 2


@pytest.mark.parametrize("acceleration", ACCELERATED)
def test_accelerated_soft_handles_lower_the_energy_with_soft_terms(knight, acceleration):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 0.5)
    h = ig.Handles.from_vertices(b, T, weights=np.linspace(0.5, 2.0, len(b)))
    p = Arap(acceleration=acceleration, iterations=200, energy_tolerance=None).prepare(mesh, h)
    p.solve(T)
    e = np.array([p.info["initial_energy"], *p.info["energies"]])
    assert np.all(np.diff(e) <= 0.0)
    q = plain(iterations=2000, tolerance=1e-11).prepare(mesh, h)
    assert rel(p.solve(T), q.solve(T), mesh) < 1e-6


@pytest.mark.parametrize("acceleration", ACCELERATED)
def test_accelerated_is_deterministic(knight, acceleration):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    p = Arap(acceleration=acceleration).prepare(mesh, h)
    a = p.solve(T)
    info = p.info
    p.solve(0.5 * (T + mesh.V[b]))
    assert np.array_equal(p.solve(T), a)
    assert p.info["energies"] == info["energies"]
    assert np.array_equal(Arap(acceleration=acceleration).prepare(mesh, h).solve(T), a)


def test_stopping_rules_and_info(knight):
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    for acc in ("none", *ACCELERATED):
        p = Arap(acceleration=acc, iterations=2000, energy_tolerance=1e-4).prepare(mesh, h)
        p.solve(T)
        i = p.info
        assert i["criterion"] == "energy_tolerance" and i["converged"] and i["iterations"] < 2000
        e = [i["initial_energy"], *i["energies"]]
        assert e[-2] - e[-1] <= 1e-4 * abs(e[-2])
        if acc == "none":  # the plain iteration stops at the first small decrease
            assert all(a - b_ > 1e-4 * abs(a) for a, b_ in itertools.pairwise(e[:-1]))
        assert len(i["times"]) == i["iterations"] and np.all(np.diff(i["times"]) >= 0)
        assert 0 < i["times"][-1] <= i["seconds"]
        assert i["acceleration"] == acc
        q = Arap(acceleration=acc, iterations=3, energy_tolerance=None).prepare(mesh, h)
        q.solve(T)
        assert q.info["criterion"] == "iterations" and not q.info["converged"] and q.info["iterations"] == 3
        r = Arap(acceleration=acc, iterations=2000, energy_tolerance=None, tolerance=1e-4).prepare(mesh, h)
        r.solve(T)
        assert r.info["criterion"] == "tolerance" and r.info["max_change"] < 1e-4


def test_energy_tolerance_ignores_a_start_off_the_handles(knight):
    """A warm start from the last drag does not meet the new targets: its (lower) energy is no
    reason to stop after one iteration."""
    mesh, b, g = knight
    h = ig.Handles.from_vertices(b, tutorial_targets(mesh.V, b, g, 0.5))
    U = Arap().prepare(mesh, h).solve(h.targets)
    T = tutorial_targets(mesh.V, b, g, 0.6)
    for acc in ("none", *ACCELERATED):
        p = Arap(acceleration=acc, energy_tolerance=1e-6).prepare(mesh, h)
        p.solve(T, initial=U)
        assert p.info["iterations"] > 2 and p.info["criterion"] != "iterations"


def test_plain_setting_is_libigls_iteration(knight):
    """acceleration="none" with 10 iterations is the plain iteration (the double reference)."""
    mesh, b, g = knight
    T = tutorial_targets(mesh.V, b, g, 1.0)
    h = ig.Handles.from_vertices(b, T)
    U = Arap(acceleration="none", iterations=10, energy_tolerance=None).prepare(mesh, h).solve(T)
    Ur = reference_arap(mesh.V, mesh.F, "spokes-and-rims", h.constraint_matrix(mesh.n_vertices), T,
                        start(mesh.V, b, T), 10)
    assert rel(U, Ur, mesh) < 1e-9


def test_warm_started_drag_converges_in_few_iterations(knight):
    """An editor's drag: from the converged last shape, a small step is within 1e-3 in <= 3 iterations."""
    mesh, b, g = knight
    T0 = tutorial_targets(mesh.V, b, g, 0.5)
    h = ig.Handles.from_vertices(b, T0)
    long = {"iterations": 3000, "energy_tolerance": None, "tolerance": 1e-10}
    U = Arap(**long).prepare(mesh, h).solve(T0)
    for acc in ACCELERATED:
        U_prev = U
        for t in (0.51, 0.52, 0.53):
            T = tutorial_targets(mesh.V, b, g, t)
            ref = Arap(**long).prepare(mesh, h)
            U_star = ref.solve(T, initial=U_prev)
            e_star = ref.info["energies"][-1]
            p = Arap(acceleration=acc, iterations=3, energy_tolerance=None).prepare(mesh, h)
            p.solve(T, initial=U_prev)
            assert p.info["energies"][-1] <= e_star * (1 + 1e-3) + 1e-12
            U_prev = U_star


@pytest.mark.parametrize("setting", SETTINGS, ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()))
def test_conformance_with_every_setting(monkeypatch, setting):
    """The deformer conformance suite passes with each setting, not only the defaults."""
    import igl_face.testing.deformer as conformance
    from igl_face.testing import checks_for

    monkeypatch.setattr(conformance, "_deformer", lambda name: Arap(**setting))
    for check in checks_for("deformer"):
        check("deformer", "arap")


@pytest.mark.parametrize("acceleration", ACCELERATED)
def test_accelerated_long_run_stays_on_surface_handles(acceleration):
    """Hundreds of accelerated steps, each combining past ones, stay on hard surface handles
    (L-BFGS's recursion amplifies the rounding off them unless candidates are put back)."""
    mesh, hs, targets = surface_handles_case()
    for energy in ENERGIES:
        p = Arap(acceleration=acceleration, energy=energy, iterations=400, energy_tolerance=None)
        U = p.prepare(mesh, hs).solve(targets)
        assert float(np.abs(hs.points(U) - targets).max()) < 1e-12 * mesh.bbox_diagonal


@pytest.mark.parametrize("acceleration", ACCELERATED)
def test_drag_is_extrapolated_and_converges_to_the_same_shape(knight, acceleration):
    """In a sequence of drags through one prepared solver, a step along the last one starts from
    the extrapolation of the last two results: closer after one iteration, the same converged shape."""
    mesh, b, g = knight
    h = ig.Handles.from_vertices(b, tutorial_targets(mesh.V, b, g, 0.5))
    tight = {"iterations": 3000, "energy_tolerance": None, "tolerance": 1e-10}
    p = Arap(acceleration=acceleration, **tight).prepare(mesh, h)
    U, results, infos = None, [], []
    for t in (0.5, 0.52, 0.54, 0.56):
        U = p.solve(tutorial_targets(mesh.V, b, g, t), initial=U)
        results.append(U)
        infos.append(p.info)
    # not the second: the circular motion from rest (t = 0 to 0.5) is no line through the next step
    assert [i["start"] for i in infos] == ["rest", "initial", "extrapolated", "extrapolated"]
    assert infos[2]["extrapolation"] == pytest.approx(1.0, rel=1e-2)  # equal steps in t (a turn: not exactly)
    T = tutorial_targets(mesh.V, b, g, 0.56)
    long = {"iterations": 5000, "energy_tolerance": None, "tolerance": 1e-11}
    assert rel(U, Arap(acceleration="none", **long).prepare(mesh, h).solve(T), mesh) < 1e-6
    fresh = Arap(acceleration=acceleration, **tight).prepare(mesh, h)
    fresh.solve(T, initial=results[2])  # the same step without the chain: from the last result
    assert fresh.info["start"] == "initial"
    assert infos[3]["energies"][0] < fresh.info["energies"][0]
    assert infos[3]["iterations"] < fresh.info["iterations"]


def test_drag_extrapolation_only_along_the_last_step_and_never_plain(knight):
    mesh, b, g = knight
    h = ig.Handles.from_vertices(b, tutorial_targets(mesh.V, b, g, 0.5))
    T0, T1 = tutorial_targets(mesh.V, b, g, 0.5), tutorial_targets(mesh.V, b, g, 0.52)
    turn = T1 + np.cross(T1 - T1.mean(axis=0), [0.0, 0.0, 1.0]) * 0.05  # a step across the last
    for acc, turned, expected in (("lbfgs", False, "extrapolated"), ("lbfgs", True, "initial"),
                                  ("none", False, "initial")):
        p = Arap(acceleration=acc, iterations=50).prepare(mesh, h)
        U0 = p.solve(T0)
        U1 = p.solve(T1, initial=U0)
        T2 = turn if turned else 2 * T1 - T0
        p.solve(T2, initial=U1)
        assert p.info["start"] == expected, (acc, turned)
        p.solve(T2, initial=U0)  # not the last result: no chain
        assert p.info["start"] == "initial"
    # plain: identical to the plain iteration from the given start, chain or not
    p = Arap(acceleration="none", iterations=7, energy_tolerance=None).prepare(mesh, h)
    U0 = p.solve(T0)
    U1 = p.solve(T1, initial=U0)
    U2 = p.solve(2 * T1 - T0, initial=U1)
    q = Arap(acceleration="none", iterations=7, energy_tolerance=None).prepare(mesh, h)
    assert np.array_equal(q.solve(2 * T1 - T0, initial=U1), U2)


def test_drag_from_the_rest_mesh_is_extrapolated_along_a_line(knight):
    """A straight drag: the step after a solve from the rest mesh extrapolates the rest-to-result step."""
    mesh, b, g = knight
    D = np.where((g == 0)[:, None], [0.0, 0.3, 0.1], 0.0) * mesh.bbox_diagonal
    h = ig.Handles.from_vertices(b, mesh.V[b] + D)
    tight = {"iterations": 3000, "energy_tolerance": None, "tolerance": 1e-10}
    p = Arap(**tight).prepare(mesh, h)
    U0 = p.solve(mesh.V[b] + D)
    U1 = p.solve(mesh.V[b] + 1.05 * D, initial=U0)
    assert p.info["start"] == "extrapolated" and p.info["extrapolation"] == pytest.approx(0.05)
    plain_start = Arap(**tight).prepare(mesh, h)
    plain_start.solve(mesh.V[b] + 1.05 * D, initial=U0)
    assert plain_start.info["start"] == "initial"
    assert p.info["energies"][0] < plain_start.info["energies"][0]
    assert rel(U1, plain_start.solve(mesh.V[b] + 1.05 * D, initial=U0), mesh) < 1e-6


@pytest.mark.parametrize("setting", [{"acceleration": "lbfgs"}, {"acceleration": "anderson"}],
                         ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()))
def test_coarse_start_converges_to_the_same_shape(converged_plain, setting):
    """A solve from rest that starts from a coarse solve ends at the plain iteration's shape."""
    mesh, h, Ur = converged_plain["bar"]
    p = Arap(coarse=0.3, iterations=3000, energy_tolerance=None, tolerance=1e-10, **setting).prepare(mesh, h)
    U = p.solve(h.targets)
    i = p.info
    assert i["start"] == "coarse" and 0 < i["coarse"]["vertices"] < mesh.n_vertices
    assert i["coarse"]["iterations"] >= 1 and 0 <= i["coarse"]["seconds"] <= i["times"][0]
    assert np.array_equal(U[h.indices], h.targets)
    e = np.array(i["energies"])
    assert np.all(np.diff(e) <= 0.0)
    assert rel(U, Ur, mesh) < 1e-6
    # a warm start ignores it; the plain iteration never has one
    p.solve(h.targets, initial=U)
    assert p.info["start"] != "coarse" and p.info["coarse"] is None
    q = Arap(coarse=0.3, acceleration="none", iterations=5, energy_tolerance=None).prepare(mesh, h)
    q.solve(h.targets)
    assert q.info["start"] == "rest"


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.5, True, "half", float("nan")])
def test_coarse_parameter_is_checked(knight, bad):
    mesh, b, _ = knight
    with pytest.raises(PluginError, match="coarse"):
        Arap(coarse=bad).prepare(mesh, ig.Handles.from_vertices(b, mesh.V[b]))
