"""Compiled small dense algebra for the fitter's kernels: a Cholesky factorisation stopped after
some columns (the trailing block is then the Schur complement), a small symmetric solve, and the
bounded quadratic program of ``igl_face.fitting.solvers.bounded_least_squares`` (its active set,
for code that runs inside numba)."""

from __future__ import annotations

import math

import numba
import numpy as np

FAST = {"reassoc", "contract", "nsz"}
"""Floating-point freedoms of the kernels: reordered sums (vectorised dot products) and fused
multiply-adds; infinities and NaNs keep their meaning (a failed factorisation, a rejected step)."""


@numba.njit(cache=True, fastmath=FAST)
def cholesky_columns(L: np.ndarray, ncol: int) -> bool:
    """Factor, in place, the first ``ncol`` columns of the lower triangle of ``L (n,n)``
    (``A = L L'``, each entry a contiguous dot product); the rows below them then hold ``L21`` and
    the trailing block the Schur complement. False when a pivot is not positive."""
    n = L.shape[0]
    for j in range(ncol):
        Lj = L[j]
        v = Lj[j]
        for k in range(j):
            v -= Lj[k] * Lj[k]
        if not v > 0.0:
            return False
        d = math.sqrt(v)
        Lj[j] = d
        inv = 1.0 / d
        i = j + 1
        while i + 4 <= n:  # four rows per pass over row j
            L0, L1, L2, L3 = L[i], L[i + 1], L[i + 2], L[i + 3]
            v0, v1, v2, v3 = L0[j], L1[j], L2[j], L3[j]
            for k in range(j):
                lk = Lj[k]
                v0 -= L0[k] * lk
                v1 -= L1[k] * lk
                v2 -= L2[k] * lk
                v3 -= L3[k] * lk
            L0[j] = v0 * inv
            L1[j] = v1 * inv
            L2[j] = v2 * inv
            L3[j] = v3 * inv
            i += 4
        while i < n:
            Li = L[i]
            v = Li[j]
            for k in range(j):
                v -= Li[k] * Lj[k]
            Li[j] = v * inv
            i += 1
    for i in range(ncol, n):
        Li = L[i]
        for j in range(ncol, i + 1):
            Lj = L[j]
            v = Li[j]
            for k in range(ncol):
                v -= Li[k] * Lj[k]
            Li[j] = v
    return True


@numba.njit(cache=True, fastmath=FAST)
def solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a small symmetric ``A`` (Cholesky; LU when not positive definite)."""
    n = b.size
    Lf = np.zeros((n, n))
    ok = True
    for i in range(n):
        for j in range(i + 1):
            v = A[i, j]
            for k in range(j):
                v -= Lf[i, k] * Lf[j, k]
            if i == j:
                if v <= 0.0:
                    ok = False
                    break
                Lf[i, i] = math.sqrt(v)
            else:
                Lf[i, j] = v / Lf[j, j]
        if not ok:
            break
    if not ok:
        return np.linalg.solve(A, b)
    z = b.copy()
    for i in range(n):
        v = z[i]
        for k in range(i):
            v -= Lf[i, k] * z[k]
        z[i] = v / Lf[i, i]
    for i in range(n - 1, -1, -1):
        v = z[i]
        for k in range(i + 1, n):
            v -= Lf[k, i] * z[k]
        z[i] = v / Lf[i, i]
    return z


@numba.njit(cache=True, fastmath=FAST)
def active_set(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``bounded_least_squares``: minimise ``x.H.x / 2 - g.x``, ``lo <= x <= hi`` (``H`` full)."""
    q = g.size
    fixed = np.zeros(q, np.bool_)
    for i in range(q):
        fixed[i] = x[i] <= lo[i] or x[i] >= hi[i]
    for _ in range(4 * q + 4):
        nfree = 0
        for i in range(q):
            if not fixed[i]:
                nfree += 1
        fi = np.empty(nfree, np.int64)
        j = 0
        for i in range(q):
            if not fixed[i]:
                fi[j] = i
                j += 1
        y = x.copy()
        if nfree:
            A = np.empty((nfree, nfree))
            b = np.empty(nfree)
            for a in range(nfree):
                i = fi[a]
                v = g[i]
                for jj in range(q):
                    if fixed[jj]:
                        v -= H[i, jj] * x[jj]
                b[a] = v
                for bb in range(nfree):
                    A[a, bb] = H[i, fi[bb]]
            sol = solve_small(A, b)
            for a in range(nfree):
                y[fi[a]] = sol[a]
        tb = math.inf
        jb = -1
        for a in range(nfree):
            i = fi[a]
            d = y[i] - x[i]
            if d < 0:
                st = (lo[i] - x[i]) / d
            elif d > 0:
                st = (hi[i] - x[i]) / d
            else:
                continue
            if st < tb:
                tb, jb = st, i
        if tb >= 1.0:
            x = y
            best, jr = -1.0, -1
            for i in range(q):
                if not fixed[i]:
                    continue
                gi = -g[i]
                for m in range(q):
                    gi += H[i, m] * x[m]
                if ((x[i] <= lo[i] and gi < 0) or (x[i] >= hi[i] and gi > 0)) and abs(gi) > best:
                    best, jr = abs(gi), i
            if jr < 0:
                return x
            fixed[jr] = False
        else:
            xn = np.empty(q)
            for i in range(q):
                xn[i] = min(max(x[i] + tb * (y[i] - x[i]), lo[i]), hi[i])
            xn[jb] = lo[jb] if y[jb] < xn[jb] else hi[jb]
            x = xn
            fixed[jb] = True
    return x
