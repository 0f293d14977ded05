"""Discrete operators shared by the linear deformers: libigl's cotangent Laplacian, Voronoi vertex
areas, and the k-harmonic operator built from them (Botsch & Sorkine 2008; libigl ``harmonic``).
"""

from __future__ import annotations

import igl
import numpy as np
import scipy.sparse as sp

from igl_face.errors import DeformError
from igl_face.mesh import Mesh


def kharmonic_operator(L: sp.spmatrix, m: np.ndarray, k: int) -> sp.csr_matrix:
    """``Q (n,n)`` sparse: ``-L (M^-1 (-L))^(k-1)`` for the cotangent ``L`` and masses ``m (n,)``.

    As libigl's ``harmonic(L, M, k, Q)``; symmetric positive semi-definite (constants in its kernel).
    """
    K = -sp.csr_matrix(L)
    Q = K
    Mi = sp.diags(1.0 / m)
    for _ in range(k - 1):
        Q = Q @ Mi @ K
    Q = sp.csr_matrix(Q)
    return sp.csr_matrix((Q + Q.T) * 0.5)


def cotangent_operators(mesh: Mesh) -> tuple[sp.csr_matrix, np.ndarray]:
    """libigl's cotangent Laplacian ``L (n,n)`` and Voronoi vertex areas ``m (n,)`` of ``mesh``.

    Raises ``DeformError`` for vertices with no area (unreferenced, or only in degenerate faces).
    """
    V, F = mesh.V, mesh.F
    n = len(V)
    L = sp.csr_matrix(igl.cotmatrix(V, F))
    m = np.zeros(n)
    d = np.asarray(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal(), dtype=np.float64)
    m[: len(d)] = d  # libigl sizes the mass matrix by the largest face index
    if L.shape != (n, n):
        L.resize((n, n))
    if not (np.isfinite(L.data).all() and np.isfinite(m).all()):
        raise DeformError("the mesh has degenerate faces: its cotangent weights are not finite")
    bad = np.flatnonzero(~(m > 0))
    if bad.size:
        raise DeformError(
            f"{bad.size} vertices have zero area (unreferenced, or only in degenerate faces), "
            f"first is vertex {int(bad[0])}; clean the mesh first"
        )
    return L, m
