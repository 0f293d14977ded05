"""Deformation energies and distortion measures shared by the deformers and their comparison.

The as-rigid-as-possible energy (Sorkine & Alexa, "As-rigid-as-possible surface modeling", SGP
2007) of a deformation of a rest mesh ``V0`` into ``U`` is a sum of weighted edge terms, each
tied to one rotation::

    E(U) = min_R  sum_t  w_t | (U[s_t] - U[d_t]) - R[r_t] (V0[s_t] - V0[d_t]) |^2

``arap_terms`` lists the terms ``(r_t, s_t, d_t, w_t)`` for the three energies libigl offers
(``igl::ARAPEnergyType``), with its weights: ``c[f,e]``, half the cotangent of the angle opposite
edge ``e`` of face ``f`` (``cotangent_weights``), shared among

- ``"spokes"``: the rotations of the edge's two end vertices (``c/2`` each): each vertex's
  rotation sees its one-ring spokes (Sorkine & Alexa 2007);
- ``"spokes-and-rims"``: the rotations of the face's three vertices (``c/3`` each): each
  vertex's rotation also sees the rim edges of its one ring (Chao et al., "A simple geometric
  model for elastic deformations", SIGGRAPH 2010);
- ``"elements"``: the rotation of the face itself (weight ``c``), one rotation per triangle.

So every edge carries its full cotangent weight in total, the three energies agree when all
rotations are equal, and the quadratic part is always ``tr(U^T (-L) U)`` with ``L`` the cotangent
Laplacian (``cotmatrix``, libigl's sign: negative semi-definite). For fixed rotations the best
positions solve ``(-L) U = rotation_rhs(A^T, P)``; for fixed positions the best rotations are
those closest to the covariances ``covariances(A, U)``, with ``A = covariance_scatter(V0, terms)``
(libigl's ``arap_rhs`` and ``covariance_scatter_matrix``). ``arap_scatter`` builds the same
operator straight from the faces, compiled, as row-compressed arrays for the deformer's kernels
(``rotations.fit_rotations_sparse``, ``rotations.scatter_rotations``). With negative cotangent
weights (obtuse triangles) the spokes energy can be negative.

Distortion measures for comparing methods: ``arap_energy``, ``dirichlet_energy`` (of the
displacement), ``area_change`` (total, signed), ``max_face_area_change``, ``max_displacement``.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
import scipy.sparse as sp

from igl_face.deform.chunks import use_parallel
from igl_face.deform.laplacian import _adjacency, _coo_to_csr, _find, cotangent_weights, vertex_adjacency
from igl_face.deform.metrics import _check_pair
from igl_face.deform.rotations import fit_rotations
from igl_face.errors import IglFaceError

ARAP_ENERGIES = ("spokes", "spokes-and-rims", "elements")

# edge e of a triangle joins corners EDGES[e] and is opposite corner e (libigl's order)
EDGES = np.array([[1, 2], [2, 0], [0, 1]])


class ArapTerms(NamedTuple):
    """The weighted edge terms of an ARAP energy: ``t`` terms over ``n_rotations`` rotations."""

    rotation: np.ndarray  # (t,) int64: which rotation the term uses
    source: np.ndarray  # (t,) int64: edge start vertex
    dest: np.ndarray  # (t,) int64: edge end vertex
    weight: np.ndarray  # (t,) float64
    n_rotations: int


def arap_terms(V0: np.ndarray, F: np.ndarray, energy: str = "spokes-and-rims",
               C: np.ndarray | None = None) -> ArapTerms:
    """The terms of ARAP energy ``energy`` on rest mesh ``V0 (n,3)``, ``F (m,3)``; see the module doc."""
    F = np.asarray(F, dtype=np.int64)
    if C is None:
        C = cotangent_weights(V0, F)
    m = len(F)
    src = F[:, EDGES[:, 0]]  # (m,3)
    dst = F[:, EDGES[:, 1]]
    if energy == "elements":
        rot = np.repeat(np.arange(m), 3).reshape(m, 3)
        return ArapTerms(rot.ravel(), src.ravel(), dst.ravel(), C.ravel().copy(), m)
    if energy == "spokes":
        rot = np.stack([src, dst], axis=2)  # (m,3,2)
        w = np.repeat(0.5 * C[:, :, None], 2, axis=2)
        s = np.repeat(src[:, :, None], 2, axis=2)
        d = np.repeat(dst[:, :, None], 2, axis=2)
    elif energy == "spokes-and-rims":
        rot = np.repeat(F[:, None, :], 3, axis=1)  # (m,3 edges,3 rotations)
        w = np.repeat(C[:, :, None] / 3.0, 3, axis=2)
        s = np.repeat(src[:, :, None], 3, axis=2)
        d = np.repeat(dst[:, :, None], 3, axis=2)
    else:
        raise IglFaceError(f"unknown ARAP energy {energy!r}; use one of {', '.join(ARAP_ENERGIES)}")
    return ArapTerms(rot.ravel(), s.ravel(), d.ravel(), w.ravel(), len(V0))


class ArapScatter(NamedTuple):
    """An ARAP energy's covariance scatter as row-compressed arrays, both ways round.

    By rotation: ``S[k][b, :] = sum_j data[j, b] U[indices[j], :]`` over ``j`` in row ``k``
    (``sum w e d^T``, the local step; ``rotations.fit_rotations_sparse``). By vertex, the
    transpose: ``rhs[v, :] = sum_j sum_b t_data[j, b] P[t_indices[j]][b, :]`` (the global
    step's right-hand side ``sum w R e`` scattered to edge ends; ``rotations.scatter_rotations``).
    """

    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    t_indptr: np.ndarray
    t_indices: np.ndarray
    t_data: np.ndarray
    n_rotations: int

    def matrix(self) -> sp.csr_matrix:
        """The scatter as ``A (3r, n)`` in ``covariance_scatter``'s layout."""
        n = len(self.t_indptr) - 1
        return sp.vstack([sp.csr_matrix((self.data[:, b].copy(), self.indices, self.indptr),
                                        shape=(self.n_rotations, n)) for b in range(3)], format="csr")


def arap_scatter(V0: np.ndarray, F: np.ndarray, energy: str = "spokes-and-rims",
                 C: np.ndarray | None = None,
                 adjacency: tuple[np.ndarray, np.ndarray] | None = None) -> ArapScatter:
    """The covariance scatter of ``energy`` on rest mesh ``V0 (n,3)``, ``F (m,3)``, compiled.

    The same operator as ``covariance_scatter(V0, arap_terms(V0, F, energy))``, built straight
    from the faces (no term list), for the deformer's per-mesh preparation. ``C`` (the
    cotangent weights) and ``adjacency`` (``vertex_adjacency``, e.g. a cotmatrix's
    ``indptr, indices``) may be passed when already computed.
    """
    V0 = np.ascontiguousarray(V0, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if energy not in ARAP_ENERGIES:
        raise IglFaceError(f"unknown ARAP energy {energy!r}; use one of {', '.join(ARAP_ENERGIES)}")
    if C is None:
        C = cotangent_weights(V0, F)
    C = np.ascontiguousarray(C, dtype=np.float64)
    n, m = len(V0), len(F)
    kind = ARAP_ENERGIES.index(energy)
    if energy == "elements":
        _, _, vf_ptr, vf = _adjacency(n, F)
        ptr, idx = np.arange(0, 3 * m + 1, 3, dtype=np.int64), np.sort(F, axis=1).ravel()
        t_ptr, t_idx = vf_ptr, vf
    else:
        if adjacency is None:
            adjacency = vertex_adjacency(n, F)
        ptr = t_ptr = np.ascontiguousarray(adjacency[0], dtype=np.int64)
        idx = t_idx = np.ascontiguousarray(adjacency[1], dtype=np.int64)
    data = np.zeros((len(idx), 3))
    t_data = np.zeros((len(t_idx), 3))
    _fill_scatter(V0, F, C, kind, ptr, idx, data, False)
    _fill_scatter(V0, F, C, kind, t_ptr, t_idx, t_data, True)
    return ArapScatter(ptr, idx, data, t_ptr, t_idx, t_data, m if energy == "elements" else n)


def covariance_scatter(V0: np.ndarray, terms: ArapTerms) -> sp.csr_matrix:
    """``A (3r, n)`` sparse: ``covariances(A, U)`` are the per-rotation ``S[k] = sum w e d^T``.

    ``e`` is a term's rest edge ``V0[s] - V0[d]``, ``d`` its deformed edge ``U[s] - U[d]``. Row
    ``b*r + k`` holds component ``b`` of rotation ``k`` (libigl's ``covariance_scatter_matrix``
    layout). The same matrix builds the global step's right-hand side (``rotation_rhs``).
    """
    V0 = np.asarray(V0, dtype=np.float64)
    r, s, d, w, nr = terms
    we = w[:, None] * (V0[s] - V0[d])  # (t,3)
    indptr, indices, data = _coo_to_csr(nr, np.concatenate([r, r]), np.concatenate([s, d]),
                                        np.concatenate([we, -we]))
    shape = (nr, len(V0))
    return sp.vstack([sp.csr_matrix((data[:, b].copy(), indices, indptr), shape=shape) for b in range(3)],
                     format="csr")


def covariances(A: sp.csr_matrix, U: np.ndarray) -> np.ndarray:
    """``S (r,3,3)``: the covariance ``sum w e d^T`` of each rotation's terms, for positions ``U (n,3)``."""
    nr = A.shape[0] // 3
    return np.ascontiguousarray((A @ U).reshape(3, nr, 3).transpose(1, 0, 2))


def rotation_rhs(AT: sp.csr_matrix, P: np.ndarray) -> np.ndarray:
    """``(n,3)``: ``sum w R e`` scattered to the terms' edge ends, ``+`` at ``s`` and ``-`` at ``d``.

    ``AT`` is ``covariance_scatter(...).T``, ``P (r,3,3)`` the fitted rotations with ``R[k] = P[k]^T``
    (so that ``|d - R e|`` is the residual). The global step solves ``(-L) U = rotation_rhs``.
    """
    return AT @ np.ascontiguousarray(P.transpose(1, 0, 2)).reshape(-1, 3)


def arap_energy(V0: np.ndarray, V: np.ndarray, F: np.ndarray, energy: str = "spokes-and-rims",
                rotation_fit: str = "horn") -> float:
    """ARAP energy of deforming ``V0 (n,3)`` into ``V (n,3)`` on faces ``F (m,3)``, best rotations.

    Summed term by term (no cancellation); 0 exactly for a rigid motion up to rounding.
    """
    V0, V, F = _check_pair(V0, V, F)
    terms = arap_terms(V0, F, energy)
    A = covariance_scatter(V0, terms)
    P = fit_rotations(covariances(A, V), method=rotation_fit)
    r, s, d, w, _ = terms
    e = V0[s] - V0[d]
    res = (V[s] - V[d]) - np.einsum("tba,tb->ta", P[r], e)  # R e with R = P^T
    return float(np.einsum("t,ti,ti->", w, res, res))


def arap_energy_terms(V0: np.ndarray, F: np.ndarray, C: np.ndarray, energy: str, U: np.ndarray,
                      P: np.ndarray) -> float:
    """``sum_t w_t |(U[s_t] - U[d_t]) - P[r_t]^T (V0[s_t] - V0[d_t])|^2`` for given rotations, compiled.

    ``V0, U (n,3) float64``, ``F (m,3) int64``, ``C (m,3)`` the cotangent weights
    (``cotangent_weights``), ``P (r,3,3)`` one rotation per vertex (``"elements"``: per face).
    Each term's residual is formed before it is squared, so the sum is accurate to rounding
    relative to itself, not to the rest energy: the deformer's accelerated iterations compare
    energies this way once their differences come near the rounding of the expanded form.
    """
    kind = ARAP_ENERGIES.index(energy)
    args = (np.ascontiguousarray(V0, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64),
            np.ascontiguousarray(C, dtype=np.float64), kind, np.ascontiguousarray(U, dtype=np.float64),
            np.ascontiguousarray(P, dtype=np.float64))
    if use_parallel(len(F)):
        return float(_energy_terms_parallel(*args))
    return float(_energy_terms_serial(*args))


@numba.njit(cache=True, nogil=True, inline="always")
def _term(V0: np.ndarray, U: np.ndarray, P: np.ndarray, r: int, s: int, d: int,
          w: float) -> float:  # pragma: no cover - compiled
    e0 = V0[s, 0] - V0[d, 0]
    e1 = V0[s, 1] - V0[d, 1]
    e2 = V0[s, 2] - V0[d, 2]
    r0 = U[s, 0] - U[d, 0] - (P[r, 0, 0] * e0 + P[r, 1, 0] * e1 + P[r, 2, 0] * e2)
    r1 = U[s, 1] - U[d, 1] - (P[r, 0, 1] * e0 + P[r, 1, 1] * e1 + P[r, 2, 1] * e2)
    r2 = U[s, 2] - U[d, 2] - (P[r, 0, 2] * e0 + P[r, 1, 2] * e1 + P[r, 2, 2] * e2)
    return w * (r0 * r0 + r1 * r1 + r2 * r2)


@numba.njit(cache=True, nogil=True, inline="always")
def _face_terms(V0: np.ndarray, F: np.ndarray, C: np.ndarray, kind: int, U: np.ndarray, P: np.ndarray,
                f: int) -> float:  # pragma: no cover - compiled
    total = 0.0
    for e in range(3):
        s = F[f, (e + 1) % 3]
        d = F[f, (e + 2) % 3]
        c = C[f, e]
        if kind == 0:
            total += _term(V0, U, P, s, s, d, 0.5 * c) + _term(V0, U, P, d, s, d, 0.5 * c)
        elif kind == 1:
            w = c / 3.0
            total += (_term(V0, U, P, F[f, 0], s, d, w) + _term(V0, U, P, F[f, 1], s, d, w)
                      + _term(V0, U, P, F[f, 2], s, d, w))
        else:
            total += _term(V0, U, P, f, s, d, c)
    return total


@numba.njit(cache=True, nogil=True)
def _energy_terms_serial(V0: np.ndarray, F: np.ndarray, C: np.ndarray, kind: int, U: np.ndarray,
                         P: np.ndarray) -> float:  # pragma: no cover - compiled
    total = 0.0
    for f in range(F.shape[0]):
        total += _face_terms(V0, F, C, kind, U, P, f)
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def _energy_terms_parallel(V0: np.ndarray, F: np.ndarray, C: np.ndarray, kind: int, U: np.ndarray,
                           P: np.ndarray) -> float:  # pragma: no cover - compiled
    total = 0.0
    for f in numba.prange(F.shape[0]):
        total += _face_terms(V0, F, C, kind, U, P, f)
    return total


@numba.njit(cache=True, nogil=True, inline="always")
def _add3(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, transpose: bool, r: int, v: int,
          w: float, e0: float, e1: float, e2: float) -> None:  # pragma: no cover - compiled
    j = _find(indptr, indices, v, r) if transpose else _find(indptr, indices, r, v)
    data[j, 0] += w * e0
    data[j, 1] += w * e1
    data[j, 2] += w * e2


@numba.njit(cache=True, nogil=True)
def _fill_scatter(V: np.ndarray, F: np.ndarray, C: np.ndarray, kind: int, indptr: np.ndarray,
                  indices: np.ndarray, data: np.ndarray, transpose: bool) -> None:  # pragma: no cover
    for f in range(F.shape[0]):
        for e in range(3):
            s = F[f, (e + 1) % 3]
            d = F[f, (e + 2) % 3]
            c = C[f, e]
            e0 = V[s, 0] - V[d, 0]
            e1 = V[s, 1] - V[d, 1]
            e2 = V[s, 2] - V[d, 2]
            if kind == 0:  # spokes: the edge's two end vertices, c/2 each
                for r in (s, d):
                    _add3(indptr, indices, data, transpose, r, s, 0.5 * c, e0, e1, e2)
                    _add3(indptr, indices, data, transpose, r, d, -0.5 * c, e0, e1, e2)
            elif kind == 1:  # spokes and rims: the face's three vertices, c/3 each
                for k in range(3):
                    r = F[f, k]
                    _add3(indptr, indices, data, transpose, r, s, c / 3.0, e0, e1, e2)
                    _add3(indptr, indices, data, transpose, r, d, -c / 3.0, e0, e1, e2)
            else:  # elements: the face, weight c
                _add3(indptr, indices, data, transpose, f, s, c, e0, e1, e2)
                _add3(indptr, indices, data, transpose, f, d, -c, e0, e1, e2)
