"""Compiled Levenberg-Marquardt refinement of scaled-orthographic views, one face at a time.

The ``gauss-newton`` refine stage's single-view iteration (``levenberg_marquardt`` with the step
of ``_bounded_step``) for many faces, each face's whole loop inside one compiled call: its normal
equations, damping, Cholesky factorisation, bounded expression step and energy stay in the cache,
and nothing is written to memory between steps. Unknowns are ordered ``[pose (6), identity (p),
expression (q)]``: the pose is the left rotation vector, the log scale and the translation.

The normal equations use the structure of the Jacobian of ``s FLIP R[:2] (mean + C x) + t``:

- the coefficient block of the fixed landmarks is ``sum_ab (M'M)_ab G_ab / sigma^2`` with the
  memoised Gram tensor ``G`` of their weight pattern (``FitCache.coefficient_gram``), stored
  symmetrised as six ``(c,c)`` blocks; faces of a rare pattern sum their fixed landmarks directly;
- the outline landmarks (a vertex per face) add their rank-2 terms ``(M C_k)'(M C_k)``;
- the pose columns and the gradient are ``C_k' Z_k`` per landmark with a ``(3,7)`` ``Z_k``.

The bounded expression weights are solved on the Schur complement of the unbounded block, which is
the trailing block of a Cholesky factorisation stopped after the unbounded columns (the same
minimiser as eliminating by solves); the active set is ``bounded_least_squares``'s.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from igl_face.fitting.dense_kernels import FAST as _FAST
from igl_face.fitting.dense_kernels import active_set, cholesky_columns


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _slot_residuals(x: np.ndarray, R: np.ndarray, s: float, t: np.ndarray, C: np.ndarray, mean: np.ndarray,
                    L: np.ndarray, ww: np.ndarray, sq: np.ndarray, r: np.ndarray, e: float) -> float:
    """``e`` plus the weighted squared residuals of one set of slots (fixed or outline
    landmarks); fills their ``s R P`` and residuals."""
    c = x.size
    for k in range(C.shape[0]):
        if ww[k] == 0.0:
            continue
        P0 = mean[k, 0]
        P1 = mean[k, 1]
        P2 = mean[k, 2]
        for i in range(c):
            xi = x[i]
            P0 += C[k, 0, i] * xi
            P1 += C[k, 1, i] * xi
            P2 += C[k, 2, i] * xi
        for a in range(3):
            sq[k, a] = s * (R[a, 0] * P0 + R[a, 1] * P1 + R[a, 2] * P2)
        r0 = sq[k, 0] + t[0] - L[k, 0]
        r1 = -sq[k, 1] + t[1] - L[k, 1]
        r[k, 0] = r0
        r[k, 1] = r1
        e += ww[k] * (r0 * r0 + r1 * r1)
    return e


@numba.njit(cache=True, fastmath=_FAST)
def _residual(x: np.ndarray, R: np.ndarray, s: float, t: np.ndarray, Cf: np.ndarray, mean_f: np.ndarray,
              Lf: np.ndarray, wwf: np.ndarray, Co: np.ndarray, mean_o: np.ndarray, Lo: np.ndarray,
              wwo: np.ndarray, prior: np.ndarray, sq_f: np.ndarray, r_f: np.ndarray, sq_o: np.ndarray,
              r_o: np.ndarray) -> float:
    """Energy at ``(x, R, s, t)``; fills the slots' ``s R P`` and residuals."""
    c = x.size
    e = _slot_residuals(x, R, s, t, Cf, mean_f, Lf, wwf, sq_f, r_f, 0.0)
    e = _slot_residuals(x, R, s, t, Co, mean_o, Lo, wwo, sq_o, r_o, e)
    ep = 0.0
    for i in range(c):
        ep += prior[i] * x[i] * x[i]
    return e + ep


@numba.njit(cache=True, fastmath=_FAST)
def _slot_terms(CT: np.ndarray, ww: np.ndarray, sq: np.ndarray, r: np.ndarray, M: np.ndarray, Hpp: np.ndarray,
                g: np.ndarray, Z: np.ndarray, JT: np.ndarray, direct: bool) -> None:
    """The pose block ``Hpp`` and pose gradient of the slots (added), their ``Z (7,3k)`` (the pose
    columns and the gradient of the coefficients are ``Z @ CT'``) and, when ``direct``, their
    weighted coefficient Jacobian ``JT (c,2k)`` (``JT JT'`` is their coefficient block)."""
    c = CT.shape[0]
    for k in range(ww.size):
        w = ww[k]
        if w == 0.0:
            for j in range(7):
                for a in range(3):
                    Z[j, 3 * k + a] = 0.0
            if direct:
                for i in range(c):
                    JT[i, 2 * k] = 0.0
                    JT[i, 2 * k + 1] = 0.0
            continue
        sqk = sq[k]
        # pose Jacobian rows (x, y): rotation (3), log scale, translation (2)
        Jx = (0.0, sqk[2], -sqk[1], sqk[0], 1.0, 0.0)
        Jy = (sqk[2], 0.0, -sqk[0], -sqk[1], 0.0, 1.0)
        rx = r[k, 0] * w
        ry = r[k, 1] * w
        for a in range(6):
            g[a] += Jx[a] * rx + Jy[a] * ry
            for b in range(a, 6):
                Hpp[a, b] += w * (Jx[a] * Jx[b] + Jy[a] * Jy[b])
        for a in range(3):
            for j in range(6):
                Z[j, 3 * k + a] = w * (M[0, a] * Jx[j] + M[1, a] * Jy[j])
            Z[6, 3 * k + a] = M[0, a] * rx + M[1, a] * ry
        if direct:
            sw = math.sqrt(w)
            for i in range(c):
                C0, C1, C2 = CT[i, 3 * k], CT[i, 3 * k + 1], CT[i, 3 * k + 2]
                JT[i, 2 * k] = sw * (M[0, 0] * C0 + M[0, 1] * C1 + M[0, 2] * C2)
                JT[i, 2 * k + 1] = sw * (M[1, 0] * C0 + M[1, 1] * C1 + M[1, 2] * C2)


@numba.njit(cache=True, fastmath=_FAST)
def _add_products(CT: np.ndarray, Z: np.ndarray, JT: np.ndarray, direct: bool, H: np.ndarray, HpT: np.ndarray,
                  g: np.ndarray) -> None:
    """``HpT[j] += CT @ Z[j]`` (``j < 6``), the coefficients' gradient ``g[6:] += CT @ Z[6]`` and,
    when ``direct``, ``JT JT'`` into ``H``'s upper coefficient block (dot products over the
    slots, several accumulators per pass)."""
    c, n = CT.shape
    Z0, Z1, Z2, Z3, Z4, Z5, Z6 = Z[0], Z[1], Z[2], Z[3], Z[4], Z[5], Z[6]
    for i in range(c):
        Ci = CT[i]
        v0 = v1 = v2 = v3 = v4 = v5 = v6 = 0.0
        for r in range(n):
            cr = Ci[r]
            v0 += Z0[r] * cr
            v1 += Z1[r] * cr
            v2 += Z2[r] * cr
            v3 += Z3[r] * cr
            v4 += Z4[r] * cr
            v5 += Z5[r] * cr
            v6 += Z6[r] * cr
        HpT[0, i] += v0
        HpT[1, i] += v1
        HpT[2, i] += v2
        HpT[3, i] += v3
        HpT[4, i] += v4
        HpT[5, i] += v5
        g[6 + i] += v6
    if direct:
        nj = JT.shape[1]
        for i in range(c):
            Ji = JT[i]
            Hi = H[6 + i]
            j = i
            while j + 4 <= c:
                A0, A1, A2, A3 = JT[j], JT[j + 1], JT[j + 2], JT[j + 3]
                u0 = u1 = u2 = u3 = 0.0
                for r in range(nj):
                    jr = Ji[r]
                    u0 += jr * A0[r]
                    u1 += jr * A1[r]
                    u2 += jr * A2[r]
                    u3 += jr * A3[r]
                Hi[6 + j] += u0
                Hi[7 + j] += u1
                Hi[8 + j] += u2
                Hi[9 + j] += u3
                j += 4
            while j < c:
                Aj = JT[j]
                u0 = 0.0
                for r in range(nj):
                    u0 += Ji[r] * Aj[r]
                Hi[6 + j] += u0
                j += 1


@numba.njit(cache=True, fastmath=_FAST)
def _normal_equations(x: np.ndarray, R: np.ndarray, s: float, CfT: np.ndarray, wwf: np.ndarray,
                      sq_f: np.ndarray, r_f: np.ndarray, CoT: np.ndarray, wwo: np.ndarray, sq_o: np.ndarray,
                      r_o: np.ndarray, Gs: np.ndarray, inv_s2: float, prior: np.ndarray, H: np.ndarray,
                      g: np.ndarray, HpT: np.ndarray, Zf: np.ndarray, JfT: np.ndarray, Zo: np.ndarray,
                      JoT: np.ndarray) -> None:
    """``H`` (upper triangle) and ``g`` at the current point (``sq``, ``r`` of its residual)."""
    c = x.size
    n = c + 6
    M = np.empty((2, 3))
    for a in range(3):
        M[0, a] = s * R[0, a]
        M[1, a] = -s * R[1, a]
    for i in range(n):
        g[i] = 0.0
        for j in range(i, n):
            H[i, j] = 0.0
    if Gs.shape[0]:
        m00 = (M[0, 0] * M[0, 0] + M[1, 0] * M[1, 0]) * inv_s2
        m11 = (M[0, 1] * M[0, 1] + M[1, 1] * M[1, 1]) * inv_s2
        m22 = (M[0, 2] * M[0, 2] + M[1, 2] * M[1, 2]) * inv_s2
        m01 = (M[0, 0] * M[0, 1] + M[1, 0] * M[1, 1]) * inv_s2
        m02 = (M[0, 0] * M[0, 2] + M[1, 0] * M[1, 2]) * inv_s2
        m12 = (M[0, 1] * M[0, 2] + M[1, 1] * M[1, 2]) * inv_s2
        G0, G1, G2, G3, G4, G5 = Gs[0], Gs[1], Gs[2], Gs[3], Gs[4], Gs[5]
        o = 0
        for i in range(c):
            Hi = H[6 + i]
            for j in range(i, c):
                Hi[6 + j] = (m00 * G0[o] + m11 * G1[o] + m22 * G2[o] + m01 * G3[o] + m02 * G4[o]
                             + m12 * G5[o])
                o += 1
    HpT[:] = 0.0
    Hpp = np.zeros((6, 6))
    direct_f = Gs.shape[0] == 0
    _slot_terms(CfT, wwf, sq_f, r_f, M, Hpp, g, Zf, JfT, direct_f)
    _add_products(CfT, Zf, JfT, direct_f, H, HpT, g)
    if wwo.size:
        _slot_terms(CoT, wwo, sq_o, r_o, M, Hpp, g, Zo, JoT, True)
        _add_products(CoT, Zo, JoT, True, H, HpT, g)
    for a in range(6):
        for b in range(a, 6):
            H[a, b] = Hpp[a, b]
        for i in range(c):
            H[a, 6 + i] = HpT[a, i]
    for i in range(c):
        H[6 + i, 6 + i] += prior[i]
        g[6 + i] += prior[i] * x[i]


@numba.njit(cache=True, fastmath=_FAST)
def _step(H: np.ndarray, mu: float, g: np.ndarray, nu: int, lo: np.ndarray, hi: np.ndarray, bounded: bool,
          L: np.ndarray, z: np.ndarray, d: np.ndarray) -> bool:
    """The step ``d`` minimising ``d.Hd.d / 2 + g.d`` with ``lo <= d[nu:] <= hi``, ``Hd`` the upper
    triangle ``H`` with its diagonal damped by ``mu`` (``H_ii + mu (H_ii + 1e-9)``); ``L`` is
    scratch. False when the unbounded block is not positive definite."""
    n = g.size
    ncol = nu if bounded else n
    for i in range(n):
        Li = L[i]
        for j in range(i):
            Li[j] = H[j, i]
        Li[i] = H[i, i] + mu * (H[i, i] + 1e-9) if mu > 0.0 else H[i, i]
    if not cholesky_columns(L, ncol):
        return False
    # L11 z = -g1, and the bounded block's right-hand side -g2 - L21 z
    for i in range(n):
        Li = L[i]
        v = -g[i]
        for k in range(min(i, ncol)):
            v -= Li[k] * z[k]
        z[i] = v / Li[i] if i < ncol else v
    q = n - ncol
    db = np.zeros(q)
    if q:
        S = np.empty((q, q))
        rr = np.empty(q)
        for e in range(q):
            for f in range(e + 1):
                S[e, f] = L[ncol + e, ncol + f]
                S[f, e] = L[ncol + e, ncol + f]
            rr[e] = z[ncol + e]
        db = active_set(S, rr, lo, hi, np.zeros(q))
        for e in range(q):
            d[ncol + e] = db[e]
        for e in range(q):  # z1 - L21' db
            Le = L[ncol + e]
            de = db[e]
            for k in range(ncol):
                z[k] -= Le[k] * de
    # L11' d1 = z1, by columns of L11' (rows of L11)
    for i in range(ncol - 1, -1, -1):
        Li = L[i]
        di = z[i] / Li[i]
        d[i] = di
        for k in range(i):
            z[k] -= Li[k] * di
    return True


@numba.njit(cache=True, fastmath=_FAST)
def _rotate(w: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``exp([w]x) @ R`` (Rodrigues, as ``batch_rotation``)."""
    w0, w1, w2 = w[0], w[1], w[2]
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = math.sqrt(th2)
    if th < 1e-12:
        a, b = 1.0, 0.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    E = np.empty((3, 3))
    E[0, 0] = 1.0 - b * (w1 * w1 + w2 * w2)
    E[0, 1] = -a * w2 + b * w0 * w1
    E[0, 2] = a * w1 + b * w0 * w2
    E[1, 0] = a * w2 + b * w0 * w1
    E[1, 1] = 1.0 - b * (w0 * w0 + w2 * w2)
    E[1, 2] = -a * w0 + b * w1 * w2
    E[2, 0] = -a * w1 + b * w0 * w2
    E[2, 1] = a * w0 + b * w1 * w2
    E[2, 2] = 1.0 - b * (w0 * w0 + w1 * w1)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]
    return out


@numba.njit(cache=True, fastmath=_FAST)
def refine_faces(Cf: np.ndarray, mean_f: np.ndarray, wf: np.ndarray, Lf: np.ndarray, coefficients: np.ndarray,
                 mean: np.ndarray, rows_o: np.ndarray, wo: np.ndarray, Lo: np.ndarray, pattern: np.ndarray,
                 Gs: np.ndarray, sigma: np.ndarray, prior: np.ndarray, p: int, lo: np.ndarray, hi: np.ndarray,
                 bounded: bool, R: np.ndarray, s: float, t: np.ndarray, x: np.ndarray, max_steps: int,
                 tolerance: float, steps: np.ndarray, energy: np.ndarray, done: np.ndarray) -> None:
    """Levenberg-Marquardt on every face ``b``, in place.

    Parameters
    ----------
    Cf : (kf,3,c) float64 coefficient rows of the fixed landmarks; mean_f : (kf,3)
    wf : (B,kf) weights (0: unused), Lf : (B,kf,2) landmarks
    coefficients : (V,3,c), mean : (V,3) every row; rows_o : (B,m) int64 outline rows, wo : (B,m)
    weights (0: unused), Lo : (B,m,2)
    pattern : (B,) int64 index into ``Gs`` (-1: sum the fixed landmarks directly)
    Gs : (npat,6,c(c+1)/2) symmetrised Gram tensors of the fixed landmarks' weight patterns, their
    upper triangles packed by rows (``symmetrised_gram``)
    sigma : (B,) noise (px); prior : (c,) the coefficients' prior weights
    p : identity count; lo, hi : (q,) expression bounds; bounded : whether any bound is finite
    R (B,3,3), s (B,), t (B,2), x (B,c) : updated; steps (B,) int64, energy (B,), done (B,) bool : out
    """
    B = x.shape[0]
    c = x.shape[1]
    q = c - p
    n = c + 6
    nu = p + 6
    kf = Cf.shape[0]
    m = rows_o.shape[1]
    H = np.zeros((n, n))
    Lw = np.zeros((n, n))
    g = np.zeros(n)
    d = np.zeros(n)
    zs = np.zeros(n)
    sq_f = np.zeros((kf, 3))
    r_f = np.zeros((kf, 2))
    sq_o = np.zeros((m, 3))
    r_o = np.zeros((m, 2))
    sq_f1 = np.zeros((kf, 3))
    r_f1 = np.zeros((kf, 2))
    sq_o1 = np.zeros((m, 3))
    r_o1 = np.zeros((m, 2))
    Co = np.zeros((m, 3, c))
    mean_o = np.zeros((m, 3))
    wwf = np.zeros(kf)
    wwo = np.zeros(m)
    x1 = np.zeros(c)
    lo_e = np.zeros(q)
    hi_e = np.zeros(q)
    empty = np.zeros((0, Gs.shape[2]))
    HpT = np.zeros((6, c))
    CfT = np.ascontiguousarray(Cf.reshape((kf * 3, c)).T)
    CoT = np.zeros((c, 3 * m))
    Zf = np.zeros((7, 3 * kf))
    JfT = np.zeros((c, 2 * kf))
    Zo = np.zeros((7, 3 * m))
    JoT = np.zeros((c, 2 * m))
    for b in range(B):
        inv_s2 = 1.0 / (sigma[b] * sigma[b])
        for k in range(kf):
            wwf[k] = wf[b, k] * inv_s2
        for k in range(m):
            wwo[k] = wo[b, k] * inv_s2
            row = rows_o[b, k]
            for a in range(3):
                mean_o[k, a] = mean[row, a]
                for i in range(c):
                    Co[k, a, i] = coefficients[row, a, i]
                    CoT[i, 3 * k + a] = coefficients[row, a, i]
        G = Gs[pattern[b]] if pattern[b] >= 0 else empty
        Rb = R[b].copy()
        sb = s[b]
        tb = t[b].copy()
        xb = x[b].copy()
        e0 = _residual(xb, Rb, sb, tb, Cf, mean_f, Lf[b], wwf, Co, mean_o, Lo[b], wwo, prior,
                       sq_f, r_f, sq_o, r_o)
        mu = 0.0
        nst = 0
        conv = False
        need = True
        for _ in range(max_steps):
            nst += 1
            if need:
                _normal_equations(xb, Rb, sb, CfT, wwf, sq_f, r_f, CoT, wwo, sq_o, r_o, G, inv_s2, prior,
                                  H, g, HpT, Zf, JfT, Zo, JoT)
                need = False
            for e in range(q):
                lo_e[e] = lo[e] - xb[p + e]
                hi_e[e] = hi[e] - xb[p + e]
            ok = _step(H, mu, g, nu, lo_e, hi_e, bounded, Lw, zs, d)
            e1 = math.inf
            if ok:
                for i in range(p):
                    x1[i] = xb[i] + d[6 + i]
                for e in range(q):
                    x1[p + e] = min(max(xb[p + e] + d[nu + e], lo[e]), hi[e])
                R1 = _rotate(d[:3], Rb)
                s1 = sb * math.exp(d[3])
                t1 = np.empty(2)
                t1[0] = tb[0] + d[4]
                t1[1] = tb[1] + d[5]
                e1 = _residual(x1, R1, s1, t1, Cf, mean_f, Lf[b], wwf, Co, mean_o, Lo[b], wwo, prior,
                               sq_f1, r_f1, sq_o1, r_o1)
            if e1 <= e0:
                conv = e0 - e1 <= tolerance * e0
                e0 = e1
                xb[:] = x1
                Rb = R1
                sb = s1
                tb = t1
                sq_f[:] = sq_f1
                r_f[:] = r_f1
                sq_o[:] = sq_o1
                r_o[:] = r_o1
                mu = mu / 10.0 if mu > 1e-6 else 0.0
                need = True
                if conv:
                    break
            else:
                mu = 1e-3 if mu == 0.0 else mu * 10.0
                if mu > 1e6:
                    break
        R[b] = Rb
        s[b] = sb
        t[b] = tb
        x[b] = xb
        steps[b] = nst
        energy[b] = e0
        done[b] = conv


def symmetrised_gram(G: np.ndarray, c: int) -> np.ndarray:
    """``(6, c(c+1)/2)`` from a ``(9,c*c)`` Gram tensor (``FitCache.coefficient_gram``): the upper
    triangles (by rows) of ``G_00, G_11, G_22, G_01 + G_10, G_02 + G_20, G_12 + G_21``, so that the
    symmetric ``sum_ab (M'M)_ab G_ab`` is six terms over half the entries."""
    G = G.reshape(3, 3, c, c)
    iu = np.triu_indices(c)
    S = np.stack([G[0, 0], G[1, 1], G[2, 2], G[0, 1] + G[1, 0], G[0, 2] + G[2, 0], G[1, 2] + G[2, 1]])
    return np.ascontiguousarray(S[:, iu[0], iu[1]])
