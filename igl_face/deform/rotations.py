"""Best-fit rotations of many 3x3 matrices (the local step of ARAP).

``fit_rotations(S)`` returns, for each ``S[r]``, the rotation ``P[r]`` maximising ``tr(P^T S[r])``
(the rotation closest to ``S[r]``, its polar factor with the reflection removed):
``P = U diag(1, 1, det(U V^T)) V^T`` for ``S = U Σ V^T``.

Two methods, both in double precision:

- ``"horn"`` (default): Horn's closed form with unit quaternions (B. K. P. Horn, "Closed-form
  solution of absolute orientation using unit quaternions", JOSA A 4(4), 1987). The best rotation
  is the eigenvector of the largest eigenvalue of a symmetric traceless 4x4 matrix ``N(S)``; that
  eigenvalue is found by Halley's method on the characteristic quartic, started above it
  (about five steps), and the eigenvector is a column of the adjugate of
  ``N - λI`` (as in Theobald's QCP method, Acta Cryst. A61, 2005). Nearly degenerate inputs,
  whose top eigenvalue is close to a multiple one, go to a cyclic Jacobi eigen-solver instead.
  Compiled with numba, cached on disk.
- ``"svd"``: numpy's batched SVD, the reference.

The quaternion result is a rotation for every finite input (it is built from a unit quaternion;
non-finite or zero matrices give the identity). It matches the SVD result to about
``1e-15 / gap`` with ``gap = (σ2 + det-sign·σ3) / |S|``, i.e. to ~1e-13 for well-conditioned
matrices. Where the best rotation is not unique (rank <= 1, or a reflection with ``σ2 == σ3``)
both methods return one of the optimal rotations.

For ARAP, ``fit_rotations_sparse`` forms the covariances from a row-compressed scatter and fits
them in one pass, and ``scatter_rotations`` is the transposed product (the global step's
right-hand side); on large inputs they run in threads where threads pay (``chunks``).
"""

from __future__ import annotations

import numba
import numpy as np

from igl_face.deform.chunks import (  # noqa: F401 - re-exported: the kernels' threads live there
    CHUNKED_THRESHOLD,
    CHUNKS,
    PARALLEL_MIN_THREADS,
    PARALLEL_THRESHOLD,
    POLICY,
    ChunkPolicy,
    chunked_workers,
    run_chunked,
    settle,
    use_parallel,
)
from igl_face.errors import IglFaceError

METHODS = ("horn", "svd")

ADJUGATE_MIN = 1e-6
"""Below this squared adjugate column norm (scale 1), the top eigenvalue is close to multiple and
its root is inexact (the root iteration converges linearly on a multiple root): fit by Jacobi instead."""

FIRST_COLUMN_MIN = 1e-3
"""The adjugate's first column (``w`` first) is used alone when its squared norm exceeds this."""


def fit_rotations(S: np.ndarray, method: str = "horn", out: np.ndarray | None = None) -> np.ndarray:
    """Best-fit rotations ``P (r,3,3) float64`` of the matrices ``S (r,3,3)``.

    ``P[r]`` maximises ``tr(P[r]^T S[r])`` over rotations (``det = +1``). ``out`` may be a
    preallocated ``(r,3,3) float64`` C-contiguous array to write into (``horn`` only).
    """
    S = np.asarray(S, dtype=np.float64)
    if S.ndim != 3 or S.shape[1:] != (3, 3):
        raise IglFaceError(f"fit_rotations: S must have shape (r,3,3), got {S.shape}")
    if method == "svd":
        return fit_rotations_svd(S)
    if method != "horn":
        raise IglFaceError(f"fit_rotations: unknown method {method!r}; use one of {METHODS}")
    S = np.ascontiguousarray(S)
    if out is None:
        out = np.empty_like(S)
    if use_parallel(S.shape[0]):
        _horn_parallel(S, out)
    else:
        _horn_serial(S, out)
    return out


def fit_rotations_svd(S: np.ndarray) -> np.ndarray:
    """The reference: ``U diag(1,1,det(U V^T)) V^T`` from numpy's SVD, ``S (r,3,3)`` to ``(r,3,3)``."""
    U, _, Vt = np.linalg.svd(np.asarray(S, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U = U.copy()
    U[:, :, 2] *= d[:, None]
    return U @ Vt




@numba.njit(cache=True, fastmath=False, nogil=True)
def _jacobi_top_eigvec(N: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    A = N.copy()
    Q = np.eye(4)
    for _sweep in range(60):
        off = 0.0
        for p in range(4):
            for q in range(p + 1, 4):
                off += A[p, q] * A[p, q]
        if off < 1e-34:
            break
        for p in range(4):
            for q in range(p + 1, 4):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(4):
                    akp = A[k, p]
                    akq = A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(4):
                    apk = A[p, k]
                    aqk = A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                for k in range(4):
                    qkp = Q[k, p]
                    qkq = Q[k, q]
                    Q[k, p] = c * qkp - s * qkq
                    Q[k, q] = s * qkp + c * qkq
    best = 0
    for k in range(1, 4):
        if A[k, k] > A[best, best]:
            best = k
    return Q[:, best].copy()


@numba.njit(cache=True, fastmath=False, nogil=True)
def _horn_one(S: np.ndarray, r: int, out: np.ndarray) -> None:  # pragma: no cover - compiled
    _horn_fit(S[r, 0, 0], S[r, 0, 1], S[r, 0, 2], S[r, 1, 0], S[r, 1, 1], S[r, 1, 2],
              S[r, 2, 0], S[r, 2, 1], S[r, 2, 2], out, r)


@numba.njit(cache=True, fastmath=False, nogil=True, inline="always")
def _horn_fit(s00: float, s01: float, s02: float, s10: float, s11: float, s12: float,
              s20: float, s21: float, s22: float, out: np.ndarray, r: int) -> None:  # pragma: no cover
    nrm = s00 * s00 + s01 * s01 + s02 * s02 + s10 * s10 + s11 * s11 + s12 * s12
    nrm += s20 * s20 + s21 * s21 + s22 * s22
    if not nrm > 0.0 or not np.isfinite(nrm):
        for i in range(3):
            for j in range(3):
                out[r, i, j] = 1.0 if i == j else 0.0
        return
    inv = 1.0 / np.sqrt(nrm)
    # Horn's matrix for rotating the first factor onto the second: best P for tr(P^T S) uses S^T.
    xx = s00 * inv
    xy = s10 * inv
    xz = s20 * inv
    yx = s01 * inv
    yy = s11 * inv
    yz = s21 * inv
    zx = s02 * inv
    zy = s12 * inv
    zz = s22 * inv
    n00 = xx + yy + zz
    n01 = yz - zy
    n02 = zx - xz
    n03 = xy - yx
    n11 = xx - yy - zz
    n12 = xy + yx
    n13 = zx + xz
    n22 = -xx + yy - zz
    n23 = yz + zy
    n33 = -xx - yy + zz
    # characteristic polynomial λ^4 + c2 λ^2 + c1 λ + c0 (N is traceless, |S|_F = 1 so c2 = -2)
    detS = xx * (yy * zz - yz * zy) - xy * (yx * zz - yz * zx) + xz * (yx * zy - yy * zx)
    c2 = -2.0
    c1 = -8.0 * detS
    s0 = n00 * n11 - n01 * n01
    s1 = n00 * n12 - n01 * n02
    s2 = n00 * n13 - n01 * n03
    s3 = n01 * n12 - n11 * n02
    s4 = n01 * n13 - n11 * n03
    s5 = n02 * n13 - n12 * n03
    k5 = n22 * n33 - n23 * n23
    k4 = n12 * n33 - n13 * n23
    k3 = n12 * n23 - n13 * n22
    k2 = n02 * n33 - n03 * n23
    k1 = n02 * n23 - n03 * n22
    k0 = n02 * n13 - n03 * n12
    c0 = s0 * k5 - s1 * k4 + s2 * k3 + s3 * k2 - s4 * k1 + s5 * k0
    lam = np.sqrt(3.0)  # >= σ1 + σ2 + σ3 >= the largest eigenvalue
    for _ in range(60):
        lam2 = lam * lam
        p = (lam2 + c2) * lam2 + c1 * lam + c0
        dp = (4.0 * lam2 + 2.0 * c2) * lam + c1
        if not dp > 0.0:
            break
        den = 2.0 * dp * dp - p * (12.0 * lam2 + 2.0 * c2)
        step = 2.0 * p * dp / den if den > 0.0 else p / dp  # Halley's step, else Newton's
        if not step > 1e-15:  # a few ulp: rounding in p would otherwise keep it stepping
            if step > 0.0:
                lam -= step
            break
        lam -= step
    a00 = n00 - lam
    a11 = n11 - lam
    a22 = n22 - lam
    a33 = n33 - lam
    a01 = n01
    a02 = n02
    a03 = n03
    a12 = n12
    a13 = n13
    a23 = n23
    # adjugate of the symmetric A = N - λI through its 2x2 minors; its columns span the eigenvector
    q5 = a22 * a33 - a23 * a23
    q4 = a12 * a33 - a13 * a23
    q3 = a12 * a23 - a13 * a22
    q2 = a02 * a33 - a03 * a23
    q1 = a02 * a23 - a03 * a22
    q0 = a02 * a13 - a03 * a12
    b00 = a11 * q5 - a12 * q4 + a13 * q3
    b10 = -a01 * q5 + a12 * q2 - a13 * q1
    b20 = a01 * q4 - a11 * q2 + a13 * q0
    b30 = -a01 * q3 + a11 * q1 - a12 * q0
    w, x, y, z = b00, b10, b20, b30
    best = b00 * b00 + b10 * b10 + b20 * b20 + b30 * b30
    if not best > FIRST_COLUMN_MIN:  # w is small (a half-turn) or the problem is near degenerate
        m0 = a00 * a11 - a01 * a01
        m1 = a00 * a12 - a01 * a02
        m2 = a00 * a13 - a01 * a03
        m3 = a01 * a12 - a11 * a02
        m4 = a01 * a13 - a11 * a03
        b11 = a00 * q5 - a02 * q2 + a03 * q1
        b21 = -a00 * q4 + a01 * q2 - a03 * q0
        b31 = a00 * q3 - a01 * q1 + a02 * q0
        b22 = a03 * m4 - a13 * m2 + a33 * m0
        b32 = -a03 * m3 + a13 * m1 - a23 * m0
        b33 = a02 * m3 - a12 * m1 + a22 * m0
        cn = b10 * b10 + b11 * b11 + b21 * b21 + b31 * b31
        if cn > best:
            best = cn
            w, x, y, z = b10, b11, b21, b31
        cn = b20 * b20 + b21 * b21 + b22 * b22 + b32 * b32
        if cn > best:
            best = cn
            w, x, y, z = b20, b21, b22, b32
        cn = b30 * b30 + b31 * b31 + b32 * b32 + b33 * b33
        if cn > best:
            best = cn
            w, x, y, z = b30, b31, b32, b33
    if best > ADJUGATE_MIN and np.isfinite(best):
        f = 1.0 / np.sqrt(best)
        w *= f
        x *= f
        y *= f
        z *= f
    else:
        N = np.empty((4, 4))
        N[0, 0] = n00
        N[0, 1] = n01
        N[0, 2] = n02
        N[0, 3] = n03
        N[1, 1] = n11
        N[1, 2] = n12
        N[1, 3] = n13
        N[2, 2] = n22
        N[2, 3] = n23
        N[3, 3] = n33
        for i in range(4):
            for j in range(i):
                N[i, j] = N[j, i]
        v = _jacobi_top_eigvec(N)
        f = 1.0 / np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3])
        w = v[0] * f
        x = v[1] * f
        y = v[2] * f
        z = v[3] * f
    out[r, 0, 0] = w * w + x * x - y * y - z * z
    out[r, 0, 1] = 2.0 * (x * y - w * z)
    out[r, 0, 2] = 2.0 * (x * z + w * y)
    out[r, 1, 0] = 2.0 * (x * y + w * z)
    out[r, 1, 1] = w * w - x * x + y * y - z * z
    out[r, 1, 2] = 2.0 * (y * z - w * x)
    out[r, 2, 0] = 2.0 * (x * z - w * y)
    out[r, 2, 1] = 2.0 * (y * z + w * x)
    out[r, 2, 2] = w * w - x * x - y * y + z * z


@numba.njit(cache=True, nogil=True)
def _horn_serial(S: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for r in range(S.shape[0]):
        _horn_one(S, r, out)


@numba.njit(cache=True, nogil=True, parallel=True)
def _horn_parallel(S: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for r in numba.prange(S.shape[0]):
        _horn_one(S, r, out)


def fit_rotations_sparse(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, U: np.ndarray,
                         out: np.ndarray, lazy: bool = False) -> float:
    """Covariances from a row-compressed scatter, and their best rotations, in one compiled pass.

    Row ``r`` of the scatter (``indptr (r+1,) int64``, ``indices (nnz,) int64``, ``data (nnz,3)``)
    gives ``S[r][b, :] = sum_j data[j, b] U[indices[j], :]`` for positions ``U (n,3)``; the best
    rotation of each ``S[r]`` (as ``fit_rotations``) is written to ``out (r,3,3)``. Returns
    ``sum_r tr(out[r]^T S[r])``. This is ARAP's local step without forming ``S``. ``lazy``: see
    ``run_chunked`` (for loops that settle themselves).
    """
    rows = len(indptr) - 1
    if use_parallel(rows):
        return float(_sparse_fit_parallel(indptr, indices, data, U, out))
    workers = chunked_workers(rows)
    if workers >= 0:
        return run_chunked(_sparse_fit_range, rows, (indptr, indices, data, U, out), workers, "fit", out,
                           lazy)
    return float(_sparse_fit_serial(indptr, indices, data, U, out))


def fit_rotations_laplacian(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, lap: np.ndarray,
                            U: np.ndarray, out: np.ndarray, lazy: bool = False) -> tuple[float, float]:
    """``fit_rotations_sparse`` and ``laplacian.laplacian_form`` in the same pass over the rows.

    For a scatter with the pattern of a Laplacian ``L (n,n)`` (one rotation per vertex, row ``r``
    over the one ring of vertex ``r``: the spokes and spokes-and-rims energies), ``lap (nnz,)``
    being ``L.data``. Returns ``(sum_r tr(out[r]^T S[r]), tr(U^T (-L) U))``, the latter summed
    over edges as ``laplacian_form`` does (the same to rounding).
    """
    rows = len(indptr) - 1
    if use_parallel(rows):
        fit, form = _sparse_fit_lap_parallel(indptr, indices, data, lap, U, out)
        return float(fit), float(form)
    workers = chunked_workers(rows)
    if workers >= 0:
        return run_chunked(_sparse_fit_lap_range, rows, (indptr, indices, data, lap, U, out), workers,
                           "fit", out, lazy)
    fit, form = _sparse_fit_lap_range(indptr, indices, data, lap, U, out, 0, rows)
    return float(fit), float(form)


@numba.njit(cache=True, nogil=True, inline="always")
def _sparse_fit_lap_row(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, lap: np.ndarray,
                        U: np.ndarray, out: np.ndarray, r: int) -> tuple[float, float]:  # pragma: no cover
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    ur0 = U[r, 0]
    ur1 = U[r, 1]
    ur2 = U[r, 2]
    form = 0.0
    for j in range(indptr[r], indptr[r + 1]):
        v = indices[j]
        a0 = data[j, 0]
        a1 = data[j, 1]
        a2 = data[j, 2]
        u0 = U[v, 0]
        u1 = U[v, 1]
        u2 = U[v, 2]
        s00 += a0 * u0
        s01 += a0 * u1
        s02 += a0 * u2
        s10 += a1 * u0
        s11 += a1 * u1
        s12 += a1 * u2
        s20 += a2 * u0
        s21 += a2 * u1
        s22 += a2 * u2
        if v != r:
            d0 = ur0 - u0
            d1 = ur1 - u1
            d2 = ur2 - u2
            form += lap[j] * (d0 * d0 + d1 * d1 + d2 * d2)
    _horn_fit(s00, s01, s02, s10, s11, s12, s20, s21, s22, out, r)
    fit = (out[r, 0, 0] * s00 + out[r, 0, 1] * s01 + out[r, 0, 2] * s02
           + out[r, 1, 0] * s10 + out[r, 1, 1] * s11 + out[r, 1, 2] * s12
           + out[r, 2, 0] * s20 + out[r, 2, 1] * s21 + out[r, 2, 2] * s22)
    return fit, 0.5 * form


@numba.njit(cache=True, nogil=True)
def _sparse_fit_lap_range(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, lap: np.ndarray,
                          U: np.ndarray, out: np.ndarray, r0: int, r1: int
                          ) -> tuple[float, float]:  # pragma: no cover - compiled
    fit = 0.0
    form = 0.0
    for r in range(r0, r1):
        a, b = _sparse_fit_lap_row(indptr, indices, data, lap, U, out, r)
        fit += a
        form += b
    return fit, form


@numba.njit(cache=True, nogil=True, parallel=True)
def _sparse_fit_lap_parallel(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, lap: np.ndarray,
                             U: np.ndarray, out: np.ndarray) -> tuple[float, float]:  # pragma: no cover
    fit = 0.0
    form = 0.0
    for r in numba.prange(len(indptr) - 1):
        a, b = _sparse_fit_lap_row(indptr, indices, data, lap, U, out, r)
        fit += a
        form += b
    return fit, form


@numba.njit(cache=True, nogil=True, inline="always")
def _sparse_fit_row(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, U: np.ndarray,
                    out: np.ndarray, r: int) -> float:  # pragma: no cover - compiled
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    for j in range(indptr[r], indptr[r + 1]):
        v = indices[j]
        a0 = data[j, 0]
        a1 = data[j, 1]
        a2 = data[j, 2]
        u0 = U[v, 0]
        u1 = U[v, 1]
        u2 = U[v, 2]
        s00 += a0 * u0
        s01 += a0 * u1
        s02 += a0 * u2
        s10 += a1 * u0
        s11 += a1 * u1
        s12 += a1 * u2
        s20 += a2 * u0
        s21 += a2 * u1
        s22 += a2 * u2
    _horn_fit(s00, s01, s02, s10, s11, s12, s20, s21, s22, out, r)
    return (out[r, 0, 0] * s00 + out[r, 0, 1] * s01 + out[r, 0, 2] * s02
            + out[r, 1, 0] * s10 + out[r, 1, 1] * s11 + out[r, 1, 2] * s12
            + out[r, 2, 0] * s20 + out[r, 2, 1] * s21 + out[r, 2, 2] * s22)


@numba.njit(cache=True, nogil=True)
def _sparse_fit_serial(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, U: np.ndarray,
                       out: np.ndarray) -> float:  # pragma: no cover - compiled
    total = 0.0
    for r in range(len(indptr) - 1):
        total += _sparse_fit_row(indptr, indices, data, U, out, r)
    return total


@numba.njit(cache=True, nogil=True)
def _sparse_fit_range(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, U: np.ndarray,
                      out: np.ndarray, r0: int, r1: int) -> float:  # pragma: no cover - compiled
    total = 0.0
    for r in range(r0, r1):
        total += _sparse_fit_row(indptr, indices, data, U, out, r)
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def _sparse_fit_parallel(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, U: np.ndarray,
                         out: np.ndarray) -> float:  # pragma: no cover - compiled
    total = 0.0
    for r in numba.prange(len(indptr) - 1):
        total += _sparse_fit_row(indptr, indices, data, U, out, r)
    return total


def scatter_rotations(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, P: np.ndarray,
                      out: np.ndarray, scale: float = 1.0, lazy: bool = False) -> np.ndarray:
    """``out[v, :] = scale * sum_j sum_b data[j, b] P[indices[j]][b, :]`` over row ``v``, compiled.

    With the by-vertex arrays of ``energies.ArapScatter`` this is ARAP's global right-hand side
    ``sum w R e`` for rotations ``R = P^T``. ``out (n,3)`` is written and returned.
    """
    rows = len(indptr) - 1
    if use_parallel(rows):
        _scatter_parallel(indptr, indices, data, P, out, scale)
    elif (workers := chunked_workers(rows)) >= 0:
        run_chunked(_scatter_range, rows, (indptr, indices, data, P, out, scale), workers, "scatter", out,
                    lazy)
    else:
        _scatter_serial(indptr, indices, data, P, out, scale)
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _scatter_row(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, P: np.ndarray,
                 out: np.ndarray, scale: float, v: int) -> None:  # pragma: no cover - compiled
    b0 = b1 = b2 = 0.0
    for j in range(indptr[v], indptr[v + 1]):
        r = indices[j]
        d0 = data[j, 0]
        d1 = data[j, 1]
        d2 = data[j, 2]
        b0 += d0 * P[r, 0, 0] + d1 * P[r, 1, 0] + d2 * P[r, 2, 0]
        b1 += d0 * P[r, 0, 1] + d1 * P[r, 1, 1] + d2 * P[r, 2, 1]
        b2 += d0 * P[r, 0, 2] + d1 * P[r, 1, 2] + d2 * P[r, 2, 2]
    out[v, 0] = scale * b0
    out[v, 1] = scale * b1
    out[v, 2] = scale * b2


@numba.njit(cache=True, nogil=True)
def _scatter_serial(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, P: np.ndarray,
                    out: np.ndarray, scale: float) -> None:  # pragma: no cover - compiled
    for v in range(len(indptr) - 1):
        _scatter_row(indptr, indices, data, P, out, scale, v)


@numba.njit(cache=True, nogil=True)
def _scatter_range(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, P: np.ndarray,
                   out: np.ndarray, scale: float, r0: int, r1: int) -> float:  # pragma: no cover
    for v in range(r0, r1):
        _scatter_row(indptr, indices, data, P, out, scale, v)
    return 0.0


@numba.njit(cache=True, nogil=True, parallel=True)
def _scatter_parallel(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, P: np.ndarray,
                      out: np.ndarray, scale: float) -> None:  # pragma: no cover - compiled
    for v in numba.prange(len(indptr) - 1):
        _scatter_row(indptr, indices, data, P, out, scale, v)
