"""Joint Gauss-Newton refinement of many independent scaled-orthographic views at once.

The batched form of the ``gauss-newton`` refine stage's single-view iteration: per face the same
Levenberg-Marquardt damped Gauss-Newton steps on the MAP energy over the camera (left rotation
vector, log-scale, translation), identity and expression, with the bounded expression step by a
Schur complement and a batched active set. Every face keeps its own damping, step count and
stopping decision; each numpy call works on all faces still iterating, so faces that need more
steps never hold the others back and the result equals the single-face iteration's.
"""

from __future__ import annotations

import numpy as np

from igl_face.fitting.batch_algebra import (
    PatternGram,
    Slots,
    batch_bounded_least_squares,
    batch_noise_pixels,
    batch_rotation,
    batch_solve,
    gram_product,
    left_multiply,
)
from igl_face.fitting.batch_state import BatchCamera, BatchState

_FLIP_ROW = np.array([1.0, -1.0])
_ROT_JAC = np.array([[0, 0, 0, 0, 0, -1], [0, 0, -1, 0, 0, 0], [0, 1, 0, 1, 0, 0]], dtype=np.float64)


def gauss_newton_batch(batch: BatchState, *, max_steps: int, tolerance: float, noise: float,
                       noise_px: float | None, blendshape_regularisation: float) -> BatchState:
    """Refine every face of ``batch`` (scaled orthographic cameras, one view per face).

    Returns the batch with new cameras and coefficients and the diagnostics ``refine_steps``,
    ``energy`` and ``refine_converged`` per face.
    """
    model = batch.model
    sl = Slots(batch)
    cache = sl.cache
    B = len(batch)
    p, q = model.n_identity, model.n_expression
    c = p + q
    p6 = p + 6
    n = c + 6
    sigma = batch_noise_pixels(batch, noise, noise_px)
    s2 = sigma**2
    kf, m = sl.rows_f.size, sl.rows_c.shape[1]
    k = kf + m
    # slot data: fixed slots first, then outline slots
    Cf = cache.coefficients[sl.rows_f]  # (kf,3,c), shared
    Cf2 = Cf.reshape(3 * kf, c)
    mean_f = cache.mean[sl.rows_f]
    Cc = cache.coefficients[sl.rows_c] if m else np.zeros((B, 0, 3, c))  # (B,m,3,c)
    Cc2 = Cc.reshape(B, 3 * m, c)
    CcT = np.ascontiguousarray(Cc2.transpose(0, 2, 1))  # (B,c,3m)
    mean_c = cache.mean[sl.rows_c] if m else np.zeros((B, 0, 3))
    L = np.concatenate([sl.L_f, sl.L_c], 1)
    ww = np.concatenate([sl.w_f, sl.w_c], 1) / s2[:, None]
    so = np.sqrt(ww[:, kf:])[..., None, None]
    lam = 1.0 if model.expression_kind == "pca" else float(blendshape_regularisation)
    prior = np.concatenate([np.ones(p), np.full(q, lam)])
    lo, hi = model.expression_bounds[:, 0], model.expression_bounds[:, 1]
    bounded = bool(q and np.isfinite(model.expression_bounds).any())
    cam = batch.camera
    R, s, t = cam.rotation.copy(), cam.scale.copy(), cam.translation.copy()
    x = np.concatenate([batch.identity, batch.expression], 1).astype(np.float64)

    pg = PatternGram(sl.rows_f, sl.w_f, cache.coefficient_gram)

    def residual(f: np.ndarray, x: np.ndarray, R: np.ndarray, s: np.ndarray, t: np.ndarray) -> tuple:
        """``sq (b,k,3)``, ``proj (b,k,2)``, ``r (b,k,2)`` of the faces ``f``."""
        b = f.size
        Pf = mean_f[None] + (Cf2 @ x.T).T.reshape(b, kf, 3)
        if m:
            Pc = mean_c[f] + np.matmul(Cc2[f], x[:, :, None]).reshape(b, m, 3)
            P = np.concatenate([Pf, Pc], 1)
        else:
            P = Pf
        sq = s[:, None, None] * np.matmul(P, R.transpose(0, 2, 1))
        proj = sq[:, :, :2] * _FLIP_ROW + t[:, None]
        return sq, proj, proj - L[f]

    def energy_of(f: np.ndarray, r: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.einsum("bk,bk->b", ww[f], (r * r).sum(2)) + ((prior * x) * x).sum(1)

    def normal_equations(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H (b,n,n)``, ``g (b,n)`` of the faces ``f`` at their current parameters."""
        b = f.size
        Rf, sf, tf, xf = R[f], s[f], t[f], x[f]
        M = sf[:, None, None] * (Rf[:, :2] * _FLIP_ROW[:, None])  # (b,2,3)
        Mt = M.transpose(0, 2, 1)
        MtM = np.matmul(Mt, M).reshape(b, 9)

        def explicit(grp: np.ndarray) -> np.ndarray:
            J = left_multiply(M[grp], Cf)
            return gram_product(J, sl.w_f[f[grp]] / s2[f[grp], None]).reshape(len(grp), c * c)

        Hcc = pg.hessian(f, MtM, sigma[f], explicit).reshape(b, c, c)
        if m:
            Jo = (left_multiply(M, Cc[f]) * so[f]).reshape(b, 2 * m, c)
            Hcc += np.matmul(np.ascontiguousarray(Jo.transpose(0, 2, 1)), Jo)
        Jp = np.zeros((b, k, 2, 6))
        Jp[:, :, :, :3] = (sq[f] @ _ROT_JAC).reshape(b, k, 2, 3)
        Jp[:, :, :, 3] = proj[f] - tf[:, None]
        Jp[:, :, 0, 4] = 1.0
        Jp[:, :, 1, 5] = 1.0
        wwf = ww[f]
        Jw = Jp * wwf[:, :, None, None]
        rw = r[f] * wwf[:, :, None]
        Hcc[:, np.arange(c), np.arange(c)] += prior
        X = Mt[:, None, :, 0, None] * Jw[:, :, None, 0] + Mt[:, None, :, 1, None] * Jw[:, :, None, 1]
        Hcp = (Cf2.T @ X[:, :kf].reshape(b, 3 * kf, 6).transpose(1, 0, 2).reshape(3 * kf, 6 * b))
        Hcp = Hcp.reshape(c, b, 6).transpose(1, 0, 2)
        if m:
            Hcp = Hcp + np.matmul(CcT[f], X[:, kf:].reshape(b, 3 * m, 6))
        # unknowns ordered [pose (6), identity (p), expression (q)]: the unbounded ones first
        Hm = np.empty((b, n, n))
        Hm[:, 6:, 6:] = Hcc
        Hm[:, 6:, :6] = Hcp
        Hm[:, :6, 6:] = Hcp.transpose(0, 2, 1)
        Jf = Jp.reshape(b, 2 * k, 6)
        Hm[:, :6, :6] = np.matmul(np.ascontiguousarray(Jw.reshape(b, 2 * k, 6).transpose(0, 2, 1)), Jf)
        YM = np.matmul(rw, M)  # (b,k,3)
        gm = np.empty((b, n))
        gm[:, 6:] = (Cf2.T @ YM[:, :kf].reshape(b, 3 * kf).T).T + prior * xf
        if m:
            gm[:, 6:] += np.matmul(YM[:, kf:].reshape(b, 1, 3 * m), Cc2[f])[:, 0]
        gm[:, :6] = np.matmul(rw.reshape(b, 1, 2 * k), Jf)[:, 0]
        return Hm, gm

    allf = np.arange(B)
    sq, proj, r = residual(allf, x, R, s, t)
    energy = energy_of(allf, r, x)
    mu = np.zeros(B)
    steps = np.zeros(B, np.int64)
    done = np.zeros(B, bool)
    need = np.ones(B, bool)
    live = np.ones(B, bool)
    # H, g of the faces whose last step was rejected (the others' are rebuilt before use)
    H = np.empty((B, n, n))
    g = np.empty((B, n))
    dg = np.arange(n)
    for _ in range(max_steps):
        f = np.flatnonzero(live)
        if f.size == 0:
            break
        steps[f] += 1
        nf = f[need[f]]
        if nf.size == f.size:  # every face moved: fresh equations, no copy of stored ones
            Hd, gd = normal_equations(f)
            need[f] = False
        else:
            if nf.size:
                H[nf], g[nf] = normal_equations(nf)
                need[nf] = False
            Hd, gd = H[f], g[f]
        mf = mu[f]
        diag = Hd[:, dg, dg]
        damp = mf > 0.0
        if damp.any():
            Hd[:, dg, dg] = diag + mf[:, None] * (diag + 1e-9)
        xf = x[f]
        d = _bounded_step(Hd, gd, p6, lo - xf[:, p:], hi - xf[:, p:], bounded)
        x1 = np.concatenate([xf[:, :p] + d[:, 6:p6], np.clip(xf[:, p:] + d[:, p6:], lo, hi)], 1)
        R1 = np.matmul(batch_rotation(d[:, :3]), R[f])
        s1 = s[f] * np.exp(d[:, 3])
        t1 = t[f] + d[:, 4:6]
        sq1, proj1, r1 = residual(f, x1, R1, s1, t1)
        e1 = energy_of(f, r1, x1)
        acc = e1 <= energy[f]
        a, ai = f[acc], np.flatnonzero(acc)
        if a.size:
            done[a] = energy[a] - e1[ai] <= tolerance * energy[a]
            x[a], R[a], s[a], t[a] = x1[ai], R1[ai], s1[ai], t1[ai]
            sq[a], proj[a], r[a] = sq1[ai], proj1[ai], r1[ai]
            energy[a] = e1[ai]
            mu[a] = np.where(mu[a] > 1e-6, mu[a] / 10.0, 0.0)
            need[a] = True
            live[a[done[a]]] = False
        rj = f[~acc]
        if rj.size:
            ri = np.flatnonzero(~acc)
            Hr = Hd[ri]
            Hr[:, dg, dg] = diag[ri]  # undamped, for the retry with more damping
            H[rj], g[rj] = Hr, gd[ri]
            mu[rj] = np.where(mu[rj] == 0.0, 1e-3, mu[rj] * 10.0)
            live[rj[mu[rj] > 1e6]] = False
    diag = {**batch.diagnostics, "refine_steps": steps, "energy": energy, "refine_converged": done}
    return batch.replace(camera=BatchCamera(s, R, t), identity=x[:, :p].copy(), expression=x[:, p:].copy(),
                         diagnostics=diag)


def _bounded_step(H: np.ndarray, g: np.ndarray, nu: int, lo: np.ndarray, hi: np.ndarray,
                  bounded: bool) -> np.ndarray:
    """The batched ``_bounded_step`` of the refine stage: minimise ``d.H.d / 2 + g.d`` with
    ``lo <= d[:, nu:] <= hi`` per face (unbounded block eliminated, active set on the Schur
    complement)."""
    if not bounded:
        return -batch_solve(H, g)
    Huu = H[:, :nu, :nu]
    Hue = H[:, :nu, nu:]
    X = batch_solve(Huu, np.concatenate([g[:, :nu, None], Hue], 2))
    x0, XC = X[:, :, 0], X[:, :, 1:]
    HueT = np.ascontiguousarray(Hue.transpose(0, 2, 1))
    S = H[:, nu:, nu:] - np.matmul(HueT, XC)
    rr = g[:, nu:] - np.matmul(HueT, x0[:, :, None])[..., 0]
    db = batch_bounded_least_squares(S, -rr, lo, hi, np.zeros(rr.shape))
    return np.concatenate([-x0 - np.matmul(XC, db[:, :, None])[..., 0], db], 1)
