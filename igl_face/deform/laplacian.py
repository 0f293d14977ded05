"""The cotangent Laplacian and the operators built from it, shared by the deformers and their metrics.

``cotangent_weights`` and ``cotmatrix`` (compiled, libigl's sign: negative semi-definite, rows sum
to zero), ``laplacian_form`` (``tr(U^T L U)``), the Voronoi masses and the k-harmonic operator
(Botsch & Sorkine 2008; libigl ``harmonic``) of the linear deformers.
"""

from __future__ import annotations

import igl
import numba
import numpy as np
import scipy.sparse as sp

from igl_face.deform.chunks import use_parallel
from igl_face.errors import DeformError
from igl_face.mesh import Mesh


def cotangent_weights(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``C (m,3) float64``: half the cotangent of the angle opposite each edge of each face.

    Edge ``e`` of face ``f`` joins ``F[f, (e+1)%3]`` and ``F[f, (e+2)%3]``, as in libigl's
    ``cotmatrix_entries``. Degenerate (zero-area) faces get weight 0 instead of infinity.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    C = np.empty((len(F), 3))
    _cot_kernel(V, F, C)
    return C


def cotmatrix(V: np.ndarray, F: np.ndarray, C: np.ndarray | None = None) -> sp.csr_matrix:
    """``L (n,n)`` sparse cotangent Laplacian, ``L[i,j] = (cot α_ij + cot β_ij)/2``, rows sum to 0.

    Its pattern is ``vertex_adjacency``: every edge and the diagonal (cancelling entries stay).
    """
    F = np.ascontiguousarray(F, dtype=np.int64)
    if C is None:
        C = cotangent_weights(V, F)
    n = len(V)
    indptr, indices = vertex_adjacency(n, F)
    data = np.zeros(len(indices))
    _fill_laplacian(F, np.ascontiguousarray(C, dtype=np.float64), indptr, indices, data)
    return sp.csr_matrix((data, indices, indptr), shape=(n, n))


def laplacian_form(L: sp.csr_matrix, U: np.ndarray) -> float:
    """``tr(U^T (-L) U) = sum_{i<j} L[i,j] |U[i] - U[j]|^2`` for a Laplacian ``L (n,n)``, ``U (n,3)``.

    Summed over edges (no cancellation between large diagonal and off-diagonal terms), compiled.
    """
    L = sp.csr_matrix(L)
    U = np.ascontiguousarray(U, dtype=np.float64)
    if use_parallel(len(L.indptr) - 1):
        return float(_laplacian_form_parallel(L.indptr, L.indices, L.data, U))
    return float(_laplacian_form_serial(L.indptr, L.indices, L.data, U))


def vertex_adjacency(n: int, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(indptr (n+1,), indices)`` int64: each vertex's neighbours and itself, sorted."""
    indptr, indices, _, _ = _adjacency(n, np.ascontiguousarray(F, dtype=np.int64))
    return indptr, indices


def locality_order(n: int, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A renumbering of the vertices that keeps mesh neighbours close in memory.

    ``(perm, inv)``, both ``(n,) int64``: new vertex ``i`` is old vertex ``perm[i]`` and old
    vertex ``j`` is new ``inv[j]`` (``V[perm]``, ``inv[F]``). Reverse Cuthill-McKee on the vertex
    adjacency (a bandwidth-reducing order: each vertex's one ring lies in a narrow band of
    indices), so that kernels gathering neighbours' values (ARAP's local step and its
    right-hand side) hit the cache: a subdivided mesh numbers its new vertices edge by edge, far
    from their neighbours.
    """
    import scipy.sparse.csgraph as csgraph

    indptr, indices = vertex_adjacency(n, F)
    A = sp.csr_matrix((np.ones(len(indices), np.int8), indices, indptr), shape=(n, n))
    perm = np.asarray(csgraph.reverse_cuthill_mckee(A, symmetric_mode=True), dtype=np.int64)
    inv = np.empty(n, np.int64)
    inv[perm] = np.arange(n, dtype=np.int64)
    return perm, inv


# ---- compiled construction kernels ------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def _cot_kernel(V: np.ndarray, F: np.ndarray, C: np.ndarray) -> None:  # pragma: no cover - compiled
    for f in range(F.shape[0]):
        for k in range(3):
            o = F[f, k]
            p = F[f, (k + 1) % 3]
            q = F[f, (k + 2) % 3]
            a0 = V[p, 0] - V[o, 0]
            a1 = V[p, 1] - V[o, 1]
            a2 = V[p, 2] - V[o, 2]
            b0 = V[q, 0] - V[o, 0]
            b1 = V[q, 1] - V[o, 1]
            b2 = V[q, 2] - V[o, 2]
            c0 = a1 * b2 - a2 * b1
            c1 = a2 * b0 - a0 * b2
            c2 = a0 * b1 - a1 * b0
            cross = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            C[f, k] = 0.5 * (a0 * b0 + a1 * b1 + a2 * b2) / cross if cross > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def _coo_to_csr(nrows: int, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Row-compressed arrays with sorted, summed duplicates; ``vals (t,k)`` carries k values."""
    t = rows.shape[0]
    k = vals.shape[1]
    start = np.zeros(nrows + 1, np.int64)
    for i in range(t):
        start[rows[i] + 1] += 1
    for r in range(nrows):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    bcols = np.empty(t, np.int64)
    bvals = np.empty((t, k))
    for i in range(t):
        p = fill[rows[i]]
        fill[rows[i]] += 1
        bcols[p] = cols[i]
        for q in range(k):
            bvals[p, q] = vals[i, q]
    indptr = np.zeros(nrows + 1, np.int64)
    indices = np.empty(t, np.int64)
    data = np.zeros((t, k))
    tmp = np.empty(k)
    nnz = 0
    for r in range(nrows):
        lo = start[r]
        hi = start[r + 1]
        for a in range(lo + 1, hi):  # insertion sort of the row's entries by column
            c = bcols[a]
            for q in range(k):
                tmp[q] = bvals[a, q]
            b = a
            while b > lo and bcols[b - 1] > c:
                bcols[b] = bcols[b - 1]
                for q in range(k):
                    bvals[b, q] = bvals[b - 1, q]
                b -= 1
            bcols[b] = c
            for q in range(k):
                bvals[b, q] = tmp[q]
        last = -1
        for a in range(lo, hi):
            if bcols[a] != last:
                last = bcols[a]
                indices[nnz] = last
                nnz += 1
            for q in range(k):
                data[nnz - 1, q] += bvals[a, q]
        indptr[r + 1] = nnz
    return indptr, indices[:nnz].copy(), data[:nnz].copy()


@numba.njit(cache=True, nogil=True)
def _adjacency(n: int, F: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    m = F.shape[0]
    vf_ptr = np.zeros(n + 1, np.int64)
    for f in range(m):
        for k in range(3):
            vf_ptr[F[f, k] + 1] += 1
    for v in range(n):
        vf_ptr[v + 1] += vf_ptr[v]
    fill = vf_ptr[:-1].copy()
    vf = np.empty(3 * m, np.int64)
    longest = 0
    for f in range(m):
        for k in range(3):
            v = F[f, k]
            vf[fill[v]] = f
            fill[v] += 1
    for v in range(n):
        longest = max(longest, vf_ptr[v + 1] - vf_ptr[v])
    buf = np.empty(2 * longest + 1, np.int64)
    indptr = np.zeros(n + 1, np.int64)
    indices = np.empty(n + 6 * m, np.int64)
    nnz = 0
    for v in range(n):
        cnt = 1
        buf[0] = v
        for a in range(vf_ptr[v], vf_ptr[v + 1]):
            f = vf[a]
            for k in range(3):
                u = F[f, k]
                if u != v:
                    buf[cnt] = u
                    cnt += 1
        for a in range(1, cnt):
            c = buf[a]
            b = a
            while b > 0 and buf[b - 1] > c:
                buf[b] = buf[b - 1]
                b -= 1
            buf[b] = c
        last = -1
        for a in range(cnt):
            if buf[a] != last:
                last = buf[a]
                indices[nnz] = last
                nnz += 1
        indptr[v + 1] = nnz
    return indptr, indices[:nnz].copy(), vf_ptr, vf


@numba.njit(cache=True, nogil=True, inline="always")
def _find(indptr: np.ndarray, indices: np.ndarray, r: int, c: int) -> int:  # pragma: no cover
    for j in range(indptr[r], indptr[r + 1]):
        if indices[j] == c:
            return j
    return -1


@numba.njit(cache=True, nogil=True)
def _fill_laplacian(F: np.ndarray, C: np.ndarray, indptr: np.ndarray, indices: np.ndarray,
                    data: np.ndarray) -> None:  # pragma: no cover - compiled
    for f in range(F.shape[0]):
        for e in range(3):
            i = F[f, (e + 1) % 3]
            j = F[f, (e + 2) % 3]
            c = C[f, e]
            data[_find(indptr, indices, i, j)] += c
            data[_find(indptr, indices, j, i)] += c
            data[_find(indptr, indices, i, i)] -= c
            data[_find(indptr, indices, j, j)] -= c


@numba.njit(cache=True, nogil=True, inline="always")
def _laplacian_row(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, U: np.ndarray,
                   i: int) -> float:  # pragma: no cover - compiled
    t = 0.0
    for j in range(indptr[i], indptr[i + 1]):
        k = indices[j]
        if k != i:
            d0 = U[i, 0] - U[k, 0]
            d1 = U[i, 1] - U[k, 1]
            d2 = U[i, 2] - U[k, 2]
            t += data[j] * (d0 * d0 + d1 * d1 + d2 * d2)
    return 0.5 * t


@numba.njit(cache=True, nogil=True)
def _laplacian_form_serial(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                           U: np.ndarray) -> float:  # pragma: no cover - compiled
    total = 0.0
    for i in range(len(indptr) - 1):
        total += _laplacian_row(indptr, indices, data, U, i)
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def _laplacian_form_parallel(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                             U: np.ndarray) -> float:  # pragma: no cover - compiled
    total = 0.0
    for i in numba.prange(len(indptr) - 1):
        total += _laplacian_row(indptr, indices, data, U, i)
    return total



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
    """The cotangent Laplacian ``L (n,n)`` (``cotmatrix``) and libigl's Voronoi vertex areas ``m (n,)``.

    Raises ``DeformError`` for vertices with no area (unreferenced, or only in degenerate faces).
    """
    V, F = mesh.V, mesh.F
    n = len(V)
    L = cotmatrix(V, F)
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
