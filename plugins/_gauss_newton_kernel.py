# ruff: noqa: ANN001, ANN202
"""Compiled single-view Gauss-Newton kernel for ``refine_gauss_newton`` (scaled orthographic).

The same iteration as the numpy path, with the identity block of the normal equations from the
memoised Gram tensor, in one ``numba`` function: a fit's small dense algebra costs microseconds,
and calling numpy for each piece would cost more than the arithmetic.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from igl_face.stages import _active_set


@nb.njit(cache=True)
def _rodrigues(w0: float, w1: float, w2: float) -> np.ndarray:
    th = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (np.sin(th) / th) * K + ((1.0 - np.cos(th)) / (th * th)) * (K @ K)


@nb.njit(cache=True)
def _chol_solve(L, B):
    """``X`` with ``L L' X = B`` for lower-triangular ``L (n,n)`` and ``B (n,m)``."""
    n, m = B.shape
    X = B.copy()
    for c in range(m):
        for i in range(n):
            v = X[i, c]
            for k in range(i):
                v -= L[i, k] * X[k, c]
            X[i, c] = v / L[i, i]
        for i in range(n - 1, -1, -1):
            v = X[i, c]
            for k in range(i + 1, n):
                v -= L[k, i] * X[k, c]
            X[i, c] = v / L[i, i]
    return X


@nb.njit(cache=True)
def _bounded_step(H, g, nu, lo, hi, bounded):
    """Minimise ``d.H.d / 2 + g.d`` with bounds on the entries from ``nu`` on, by eliminating the
    first ``nu`` (unbounded) entries with a Cholesky factorisation (Schur complement)."""
    n = g.size
    q = n - nu
    A = np.ascontiguousarray(H[:nu, :nu])
    rhs = np.empty((nu, q + 1))
    rhs[:, 0] = g[:nu]
    rhs[:, 1:] = H[:nu, nu:]
    X = _chol_solve(np.linalg.cholesky(A), rhs)
    d = np.empty(n)
    x0 = np.ascontiguousarray(X[:, 0])
    if q == 0:
        d[:] = -x0
        return d
    C = np.ascontiguousarray(H[:nu, nu:])
    XC = np.ascontiguousarray(X[:, 1:])
    S = np.ascontiguousarray(H[nu:, nu:]) - C.T @ XC
    r = g[nu:] - C.T @ x0
    db = _active_set(S, -r, lo, hi, np.zeros(q)) if bounded else -np.linalg.solve(S, r)
    d[nu:] = db
    d[:nu] = -x0 - XC @ db
    return d


@nb.njit(cache=True)
def _residuals(mean, Bf, Ef, L, a, e, R, s, t):
    k = L.shape[0]
    P = mean.copy().reshape(k * 3)
    P += Bf @ a
    if e.size:
        P += Ef @ e
    P3 = P.reshape(k, 3)
    M = np.empty((2, 3))
    for c in range(3):
        M[0, c] = s * R[0, c]
        M[1, c] = -s * R[1, c]
    proj = P3 @ M.T
    for i in range(k):
        proj[i, 0] += t[0]
        proj[i, 1] += t[1]
    return P3, M, proj, proj - L


@nb.njit(cache=True)
def _energy(mean, Bf, Ef, L, ww, a, e, R, s, t, lam):
    r = _residuals(mean, Bf, Ef, L, a, e, R, s, t)[3]
    E = a @ a + lam * (e @ e)
    for i in range(L.shape[0]):
        E += ww[i] * (r[i, 0] * r[i, 0] + r[i, 1] * r[i, 1])
    return E


@nb.njit(cache=True)
def gauss_newton_single(mean, B, E, L, ww, G, inv_s2, outline, R, s, t, a, e, lo, hi, lam,
                        bounded, max_steps, tol):
    """Damped Gauss-Newton on one view; returns ``R, s, t, a, e, steps, energy``.

    ``mean (k,3)``, ``B (k,3,p)``, ``E (k,3,q)``, ``L (k,2)``, ``ww (k,)`` weights / sigma^2,
    ``G (9,p*p)`` the Gram tensor of the rows not in ``outline (kc,)`` (weights only; scaled by
    ``inv_s2``), ``outline`` row indices summed directly.
    """
    k, p, q = L.shape[0], B.shape[2], E.shape[2]
    m = 6 + q
    n = p + m
    Bf = B.reshape(k * 3, p)
    Ef = E.reshape(k * 3, q)
    energy = _energy(mean, Bf, Ef, L, ww, a, e, R, s, t, lam)
    mu = 0.0
    steps = 0
    need = True
    H = np.zeros((n, n))
    g = np.zeros(n)
    for _ in range(max_steps):
        steps += 1
        if need:
            P, M, proj, r = _residuals(mean, Bf, Ef, L, a, e, R, s, t)
            MtM = (M.T @ M).reshape(9) * inv_s2
            H[:, :] = 0.0
            H[:p, :p] = (MtM @ G).reshape(p, p)
            kc = outline.size
            if kc:
                Jc = np.empty((2 * kc, p))
                for ii in range(kc):
                    i = outline[ii]
                    sw = np.sqrt(ww[i])
                    for rr in range(2):
                        Jc[2 * ii + rr] = sw * (M[rr, 0] * B[i, 0] + M[rr, 1] * B[i, 1] + M[rr, 2] * B[i, 2])
                H[:p, :p] += Jc.T @ Jc
            Jr = np.zeros((k, 2, m))
            sq = s * (P @ R.T)
            for i in range(k):
                Jr[i, 0, 1] = sq[i, 2]
                Jr[i, 0, 2] = -sq[i, 1]
                Jr[i, 1, 0] = sq[i, 2]
                Jr[i, 1, 2] = -sq[i, 0]
                Jr[i, 0, 3] = proj[i, 0] - t[0]
                Jr[i, 1, 3] = proj[i, 1] - t[1]
                Jr[i, 0, 4] = 1.0
                Jr[i, 1, 5] = 1.0
                for j in range(q):
                    for rr in range(2):
                        Jr[i, rr, 6 + j] = (M[rr, 0] * E[i, 0, j] + M[rr, 1] * E[i, 1, j]
                                            + M[rr, 2] * E[i, 2, j])
            MtJ = np.empty((k, 3, m))
            rM = np.empty((k, 3))
            for i in range(k):
                for c in range(3):
                    rM[i, c] = ww[i] * (r[i, 0] * M[0, c] + r[i, 1] * M[1, c])
                    for j in range(m):
                        MtJ[i, c, j] = ww[i] * (M[0, c] * Jr[i, 0, j] + M[1, c] * Jr[i, 1, j])
            Hx = Bf.T @ MtJ.reshape(k * 3, m)
            H[:p, p:] = Hx
            H[p:, :p] = Hx.T
            Jf = Jr.reshape(2 * k, m)
            Jw = Jf.copy()
            for i in range(k):
                Jw[2 * i] *= ww[i]
                Jw[2 * i + 1] *= ww[i]
            H[p:, p:] = Jw.T @ Jf
            g[:p] = Bf.T @ rM.reshape(k * 3) + a
            g[p:] = Jw.T @ r.reshape(2 * k)
            for j in range(q):
                g[p + 6 + j] += lam * e[j]
            for j in range(p):
                H[j, j] += 1.0
            for j in range(q):
                H[p + 6 + j, p + 6 + j] += lam
            need = False
        Hd = H.copy()
        for j in range(n):
            Hd[j, j] += mu * (H[j, j] + 1e-9)
        d = _bounded_step(Hd, g, p + 6, lo - e, hi - e, bounded)
        a1 = a + d[:p]
        R1 = _rodrigues(d[p], d[p + 1], d[p + 2]) @ R
        s1 = s * np.exp(d[p + 3])
        t1 = t + d[p + 4 : p + 6]
        e1 = np.minimum(np.maximum(e + d[p + 6 :], lo), hi)
        new_energy = _energy(mean, Bf, Ef, L, ww, a1, e1, R1, s1, t1, lam)
        if new_energy <= energy:
            done = energy - new_energy <= tol * energy
            a, R, s, t, e = a1, R1, s1, t1, e1
            energy = new_energy
            mu = mu / 10.0 if mu > 1e-6 else 0.0
            need = True
            if done:
                break
        else:
            mu = 1e-3 if mu == 0.0 else mu * 10.0
            if mu > 1e6:
                break
    return R, s, t, a, e, steps, energy
