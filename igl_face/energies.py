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
(libigl's ``arap_rhs`` and ``covariance_scatter_matrix``). Note that with negative cotangent
weights (obtuse triangles) the spokes energy can be negative.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from igl_face.errors import IglFaceError, MeshError
from igl_face.mesh import validate_arrays
from igl_face.rotations import fit_rotations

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


def cotangent_weights(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``C (m,3) float64``: half the cotangent of the angle opposite each edge of each face.

    Edge ``e`` of face ``f`` joins ``F[f, (e+1)%3]`` and ``F[f, (e+2)%3]``, as in libigl's
    ``cotmatrix_entries``. Degenerate (zero-area) faces get weight 0 instead of infinity.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    P = V[F]  # (m,3,3)
    C = np.zeros((len(F), 3))
    for k in range(3):
        a = P[:, (k + 1) % 3] - P[:, k]
        b = P[:, (k + 2) % 3] - P[:, k]
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        dot = np.einsum("ij,ij->i", a, b)
        ok = cross > 0
        C[ok, k] = 0.5 * dot[ok] / cross[ok]
    return C


def cotmatrix(V: np.ndarray, F: np.ndarray, C: np.ndarray | None = None) -> sp.csr_matrix:
    """``L (n,n)`` sparse cotangent Laplacian, ``L[i,j] = (cot α_ij + cot β_ij)/2``, rows sum to 0."""
    F = np.asarray(F, dtype=np.int64)
    if C is None:
        C = cotangent_weights(V, F)
    n = len(V)
    i = F[:, EDGES[:, 0]].ravel()
    j = F[:, EDGES[:, 1]].ravel()
    c = C.ravel()
    L = sp.coo_matrix(
        (np.concatenate([c, c, -c, -c]), (np.concatenate([i, j, i, j]), np.concatenate([j, i, i, j]))),
        shape=(n, n),
    )
    return L.tocsr()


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


def covariance_scatter(V0: np.ndarray, terms: ArapTerms) -> sp.csr_matrix:
    """``A (3r, n)`` sparse: ``covariances(A, U)`` are the per-rotation ``S[k] = sum w e d^T``.

    ``e`` is a term's rest edge ``V0[s] - V0[d]``, ``d`` its deformed edge ``U[s] - U[d]``. Row
    ``b*r + k`` holds component ``b`` of rotation ``k`` (libigl's ``covariance_scatter_matrix``
    layout). The same matrix builds the global step's right-hand side (``rotation_rhs``).
    """
    V0 = np.asarray(V0, dtype=np.float64)
    r, s, d, w, nr = terms
    n = len(V0)
    rows = np.concatenate([r, r])
    cols = np.concatenate([s, d])
    we = w[:, None] * (V0[s] - V0[d])  # (t,3)
    blocks = []
    for b in range(3):
        Ab = sp.csr_matrix((np.concatenate([we[:, b], -we[:, b]]), (rows, cols)), shape=(nr, n))
        Ab.sum_duplicates()
        blocks.append(Ab)
    return sp.vstack(blocks, format="csr")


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


def _check_pair(V0: object, V: object, F: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V0a, Fa = validate_arrays(V0, F, source="V0")
    Va, _ = validate_arrays(V, Fa, source="V")
    if Va.shape != V0a.shape:
        raise MeshError(f"V has shape {Va.shape} but the rest vertices V0 have {V0a.shape}")
    return V0a, Va, Fa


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


def dirichlet_energy(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """``1/2 tr(D^T (-L) D)`` of the displacement ``D = V - V0``, cotangent Laplacian ``L`` of ``V0``."""
    V0, V, F = _check_pair(V0, V, F)
    D = V - V0
    L = cotmatrix(V0, F)
    return float(-0.5 * np.einsum("ij,ij->", D, L @ D))


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64`` triangle areas."""
    P = np.asarray(V, dtype=np.float64)[np.asarray(F)]
    return 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)


def area_change(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Relative change of the total surface area, signed: ``(A(V) - A(V0)) / A(V0)``."""
    V0, V, F = _check_pair(V0, V, F)
    a0 = face_areas(V0, F).sum()
    if a0 <= 0:
        raise MeshError("V0: the rest mesh has zero area")
    return float((face_areas(V, F).sum() - a0) / a0)


def max_face_area_change(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Largest relative area change of one face, ``max |a_f - a0_f| / a0_f``.

    Faces of zero rest area are skipped.
    """
    V0, V, F = _check_pair(V0, V, F)
    a0 = face_areas(V0, F)
    a = face_areas(V, F)
    ok = a0 > 0
    if not ok.any():
        raise MeshError("V0: the rest mesh has zero area")
    return float(np.max(np.abs(a[ok] - a0[ok]) / a0[ok]))


def max_displacement(V0: np.ndarray, V: np.ndarray) -> float:
    """Largest vertex displacement ``max_i |V[i] - V0[i]|``."""
    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    if V.shape != V0.shape or V0.ndim != 2 or V0.shape[1] != 3:
        raise MeshError(f"V and V0 must both have shape (n,3), got {V.shape} and {V0.shape}")
    return float(np.linalg.norm(V - V0, axis=1).max())
