"""Vectorised forms of the fitter's small algebra, over a batch of ``B`` independent faces.

Each function here is the batched twin of a single-face primitive (``affine_camera``,
``nearest_scaled_rotation``, ``bounded_least_squares``, ``FitCache.points``, ``noise_pixels``,
the Gram-tensor Hessians) and computes the same thing for every face in a few numpy calls.
Landmarks are laid out in *slots*: the model's fixed landmarks (the same vertex for every face)
and the outline landmarks (a vertex per face); a slot that does not take part has weight 0, so
sums over slots equal the single-face sums over active landmarks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.camera import FLIP
from igl_face.fitting.outline import contour_landmarks, fixed_correspondences
from igl_face.fitting.state import FitCache, fit_cache


class NotVectorisable(Exception):
    """The batch's correspondences do not follow the fixed/outline layout (a third-party contour
    stage moved a fixed landmark): the caller falls back to the loop over faces."""


class Slots:
    """A batch's landmarks as fixed slots (shared rows) and outline slots (rows per face).

    Attributes
    ----------
    fixed : (kf,) int64 landmark indices with a fixed model vertex; rows_f : (kf,) their rows
    w_f : (B,kf) float64 weights (0 where missing), L_f : (B,kf,2) landmarks (0 where unused)
    contour : (B,m) int64 landmark index of each outline slot (active ones first)
    rows_c : (B,m) int64 rows, w_c : (B,m) weights (0 where unused), L_c : (B,m,2)
    """

    def __init__(self, batch: BatchState) -> None:
        model = batch.model
        cache = fit_cache(model)
        self.cache = cache
        corr0 = fixed_correspondences(model)
        c = contour_landmarks()
        cmask = np.zeros(68, bool)
        cmask[c] = True
        fixed = np.flatnonzero((corr0 >= 0) & ~cmask)
        other = np.flatnonzero((corr0 < 0) & ~cmask)
        if batch.camera is not None and batch.camera.objects is not None:
            raise NotVectorisable  # a camera model other than the affine ones
        corr, w = batch.correspondences, batch.weights
        act = (corr >= 0) & (w > 0)
        if (act[:, fixed] & (corr[:, fixed] != corr0[fixed])).any() or act[:, other].any():
            raise NotVectorisable
        L = batch.landmarks
        self.fixed = fixed
        self.rows_f = cache.row_of[corr0[fixed]]
        self.w_f = np.where(act[:, fixed], w[:, fixed], 0.0)
        self.L_f = np.where(act[:, fixed, None], L[:, fixed], 0.0)
        ac = act[:, c]
        m = int(ac.sum(1).max()) if len(batch) else 0
        order = np.argsort(~ac, axis=1, kind="stable")[:, :m]
        self.contour = c[order]
        take = np.take_along_axis
        self.active_c = take(ac, order, 1)
        self.rows_c = cache.row_of[np.maximum(take(corr[:, c], order, 1), 0)]
        self.w_c = np.where(self.active_c, take(w[:, c], order, 1), 0.0)
        self.L_c = np.where(self.active_c[..., None], L[np.arange(len(batch))[:, None], self.contour], 0.0)

    def points(self, identity: np.ndarray, expression: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model points ``(B,kf,3)`` of the fixed slots and ``(B,m,3)`` of the outline slots."""
        return (batch_points(self.cache, self.rows_f, identity, expression),
                batch_points(self.cache, self.rows_c, identity, expression))


def batch_points(cache: FitCache, rows: np.ndarray, identity: np.ndarray,
                 expression: np.ndarray) -> np.ndarray:
    """``(B,k,3)`` model points (``FitCache.points``) of ``rows``: ``(k,)`` shared by every face (one
    matrix product for the batch) or ``(B,k)`` per face."""
    B = identity.shape[0]
    q = expression.shape[1]
    if rows.ndim == 1:
        k = rows.size
        P = cache.mean[rows][None] + (cache.identity[rows].reshape(3 * k, -1) @ identity.T).T.reshape(B, k, 3)
        if q:
            P += (cache.expression[rows].reshape(3 * k, -1) @ expression.T).T.reshape(B, k, 3)
        return P
    k = rows.shape[1]
    if k == 0:
        return np.zeros((B, 0, 3))
    P = cache.mean[rows] + np.matmul(cache.identity[rows].reshape(B, 3 * k, -1),
                                     identity[:, :, None]).reshape(B, k, 3)
    if q:
        P += np.matmul(cache.expression[rows].reshape(B, 3 * k, -1), expression[:, :, None]).reshape(B, k, 3)
    return P


def batch_noise_pixels(batch: BatchState, noise: float, noise_px: float | None) -> np.ndarray:
    """``(B,)`` landmark noise in pixels (``noise_pixels``) of every face."""
    if noise_px is not None:
        return np.full(len(batch), float(noise_px))
    scale = batch.camera.depth_scale if batch.camera is not None else np.ones(len(batch))
    return float(noise) * fit_cache(batch.model).eye_distance * scale


def _wsum(w: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``(B,d)``: ``sum_k w[b,k] X[b,k,:]``."""
    return np.matmul(w[:, None, :], X)[:, 0]


def batch_affine_camera(P: np.ndarray, L: np.ndarray,
                        w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``affine_camera`` for every face: ``P (B,k,3)``, ``L (B,k,2)``, ``w (B,k)`` (0: unused).

    Returns ``A (B,2,3)``, ``t (B,2)`` and ``ok (B,) bool`` (False where the correspondences do not
    determine a camera; those faces' values are NaN).
    """
    sw = w / w.sum(1, keepdims=True)
    pc, lc = _wsum(sw, P), _wsum(sw, L)
    Pn, Ln = P - pc[:, None], L - lc[:, None]
    sp = np.sqrt(np.einsum("bk,bk->b", sw, (Pn * Pn).sum(2)))
    sl = np.sqrt(np.einsum("bk,bk->b", sw, (Ln * Ln).sum(2)))
    sp[sp == 0] = 1.0
    sl[sl == 0] = 1.0
    Q = Pn / sp[:, None, None]
    Qw = Q * w[:, :, None]
    Qwt = Qw.transpose(0, 2, 1)
    N = Qwt @ Q
    rhs = Qwt @ (Ln / sl[:, None, None])
    ev = np.linalg.eigvalsh(N)
    well = ev[:, 0] > 1e-10 * ev[:, 2]
    X = np.empty((len(P), 3, 2))
    if well.all():
        X = np.linalg.solve(N, rhs)
    else:
        if well.any():
            X[well] = np.linalg.solve(N[well], rhs[well])
        for i in np.flatnonzero(~well):  # (nearly) coplanar points: the minimum-norm camera, rare
            u = w[i] > 0
            r = np.sqrt(w[i, u])[:, None]
            X[i] = np.linalg.lstsq(r * Q[i, u], r * (Ln[i, u] / sl[i]), rcond=None)[0]
    A = (sl / sp)[:, None, None] * X.transpose(0, 2, 1)
    ok = np.isfinite(A).all(axis=(1, 2))
    t = lc - np.matmul(A, pc[:, :, None])[..., 0]
    return A, t, ok


def batch_nearest_scaled_rotation(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``nearest_scaled_rotation`` of every ``A (B,2,3)``: ``s (B,)``, ``R (B,3,3)``."""
    Bm = FLIP @ A
    BB = Bm @ Bm.transpose(0, 2, 1)
    p, q, r = BB[:, 0, 0], BB[:, 0, 1], BB[:, 1, 1]
    det = p * r - q * q
    closed = det > 1e-12 * (p + r) ** 2
    a = np.empty((len(A), 3))
    b = np.empty((len(A), 3))
    S = np.empty(len(A))
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(np.where(closed, det, 1.0))
        tau = np.sqrt(p + r + 2.0 * sd)
        k = 1.0 / (sd * tau)
        a[:] = k[:, None] * ((r + sd)[:, None] * Bm[:, 0] - q[:, None] * Bm[:, 1])
        b[:] = k[:, None] * ((p + sd)[:, None] * Bm[:, 1] - q[:, None] * Bm[:, 0])
        S[:] = 0.5 * tau
    if not closed.all():
        o = ~closed & np.isfinite(Bm).all(axis=(1, 2))
        if o.any():
            U, Sv, Vt = np.linalg.svd(Bm[o], full_matrices=False)
            UV = U @ Vt
            a[o], b[o], S[o] = UV[:, 0], UV[:, 1], Sv.mean(1)
        a[~closed & ~o] = np.nan
        b[~closed & ~o] = np.nan
    R = np.stack([a, b, np.cross(a, b)], axis=1)
    return S, R


def batch_rotation(w: np.ndarray) -> np.ndarray:
    """``(B,3,3)`` rotations ``exp([w]x)`` of rotation vectors ``w (B,3)`` (Rodrigues)."""
    w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = np.sqrt(th2)
    small = th < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(small, 1.0, np.sin(th) / np.where(small, 1.0, th))
        b = np.where(small, 0.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))
    R = np.empty((len(w), 3, 3))
    R[:, 0, 0] = 1.0 - b * (w1 * w1 + w2 * w2)
    R[:, 0, 1] = -a * w2 + b * w0 * w1
    R[:, 0, 2] = a * w1 + b * w0 * w2
    R[:, 1, 0] = a * w2 + b * w0 * w1
    R[:, 1, 1] = 1.0 - b * (w0 * w0 + w2 * w2)
    R[:, 1, 2] = -a * w0 + b * w1 * w2
    R[:, 2, 0] = -a * w1 + b * w0 * w2
    R[:, 2, 1] = a * w0 + b * w1 * w2
    R[:, 2, 2] = 1.0 - b * (w0 * w0 + w1 * w1)
    return R


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """``(B,4)`` unit quaternions ``(w, x, y, z)``, ``w >= 0``, of rotations ``R (B,3,3)``."""
    R = np.asarray(R, np.float64)
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cand = np.stack([
        np.stack([1 + tr, R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1),
        np.stack([R[:, 2, 1] - R[:, 1, 2], 1 + R[:, 0, 0] - R[:, 1, 1] - R[:, 2, 2],
                  R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0]], 1),
        np.stack([R[:, 0, 2] - R[:, 2, 0], R[:, 0, 1] + R[:, 1, 0],
                  1 - R[:, 0, 0] + R[:, 1, 1] - R[:, 2, 2], R[:, 1, 2] + R[:, 2, 1]], 1),
        np.stack([R[:, 1, 0] - R[:, 0, 1], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1],
                  1 - R[:, 0, 0] - R[:, 1, 1] + R[:, 2, 2]], 1),
    ], 1)  # (B,4 candidates,4); the candidate with the largest diagonal term is well conditioned
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], 1)
    qv = cand[np.arange(len(R)), np.argmax(diag, 1)]
    qv /= np.linalg.norm(qv, axis=1, keepdims=True)
    return qv * np.where(qv[:, :1] < 0, -1.0, 1.0)


def batch_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for every ``A (B,n,n)``, ``b (B,n)`` or ``(B,n,m)``; a singular face gets the
    least-squares solution instead of failing the batch."""
    vec = b.ndim == A.ndim - 1
    rhs = b[..., None] if vec else b
    try:
        x = np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError:
        x = np.empty(rhs.shape)
        for i in range(len(A)):  # only after a singular face: rare
            try:
                x[i] = np.linalg.solve(A[i], rhs[i])
            except np.linalg.LinAlgError:
                x[i] = np.linalg.lstsq(A[i], rhs[i], rcond=None)[0]
    return x[..., 0] if vec else x


def batch_bounded_least_squares(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                                x0: np.ndarray) -> np.ndarray:
    """``bounded_least_squares`` for every face: minimise ``x.H.x / 2 - g.x``, ``lo <= x <= hi``.

    ``H (B,q,q)``, ``g (B,q)``, ``lo``/``hi`` ``(q,)`` or ``(B,q)``, ``x0 (B,q)``. The same primal
    active-set iteration for every face at once; a face leaves the loop when its optimality
    conditions hold, the others go on (fixed variables become rows of the identity).
    """
    B, q = g.shape
    if q == 0:
        return np.zeros((B, 0))
    lo = np.broadcast_to(lo, (B, q))
    hi = np.broadcast_to(hi, (B, q))
    x = np.clip(x0, lo, hi)
    fixed = (x <= lo) | (x >= hi)
    live = np.ones(B, bool)
    eye = np.eye(q, dtype=bool)
    for _ in range(4 * q + 4):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        Hs, gs, xs, fs, los, his = H[idx], g[idx], x[idx], fixed[idx], lo[idx], hi[idx]
        free = ~fs
        A = np.where(free[:, :, None] & free[:, None, :], Hs, eye)
        b = gs - np.matmul(Hs, np.where(fs, xs, 0.0)[:, :, None])[..., 0]
        y = batch_solve(A, np.where(free, b, xs))
        y = np.where(free, y, xs)
        d = y - xs
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            st = np.where(free & (d < 0), (los - xs) / d, np.where(free & (d > 0), (his - xs) / d, np.inf))
        j = np.argmin(st, 1)
        r = np.arange(idx.size)
        t = st[r, j]
        full = t >= 1.0
        # full step: accept y, then release the fixed variable with the largest wrong-signed gradient
        grad = np.matmul(Hs, y[:, :, None])[..., 0] - gs
        rel = fs & (((y <= los) & (grad < 0)) | ((y >= his) & (grad > 0)))
        score = np.where(rel, np.abs(grad), -1.0)
        jr = np.argmax(score, 1)
        release = full & rel.any(1)
        xs_new = np.where(full[:, None], y, xs)
        # partial step: move to the first bound hit and fix that variable
        part = ~full
        if part.any():
            with np.errstate(invalid="ignore"):  # inf * 0 on faces taking the full step
                xp = np.minimum(np.maximum(xs + t[:, None] * d, los), his)
            xp = np.where(part[:, None], xp, xs)
            hit = np.where(y[r, j] < xp[r, j], los[r, j], his[r, j])
            xp[r, j] = hit
            xs_new = np.where(part[:, None], xp, xs_new)
            fs = fs.copy()
            fs[r[part], j[part]] = True
        fs[r[release], jr[release]] = False
        x[idx] = xs_new
        fixed[idx] = fs
        live[idx[full & ~release]] = False
    return x


class PatternGram:
    """The fixed landmarks' Hessian block ``((M'M).ravel() @ G) / sigma^2`` of many faces.

    Faces with the same missing-landmark pattern (the same weights ``w (B,kf)`` on the shared
    ``rows (kf,)``) share the memoised Gram tensor ``gram(rows, w) -> (9, n*n)``: one matrix
    product per pattern. Faces whose pattern is rarer than ``min_count`` take
    ``explicit(faces) -> (b, n*n)`` (their Jacobians' products) instead, so that a batch of
    faces all missing different landmarks costs no loop over them.
    """

    def __init__(self, rows: np.ndarray, w: np.ndarray, gram: Callable[[np.ndarray, np.ndarray], np.ndarray],
                 min_count: int = 4) -> None:
        if len(w) and (w == w[0]).all():
            uniq, inv, counts = w[:1], np.zeros(len(w), np.int64), np.array([len(w)])
        else:
            uniq, inv, counts = np.unique(w, axis=0, return_inverse=True, return_counts=True)
        self.inv = inv.ravel()
        self.rare = counts[self.inv] < min_count
        self.grams = {}
        for u in np.flatnonzero(counts >= min_count):
            keep = uniq[u] > 0
            self.grams[int(u)] = gram(rows[keep], uniq[u][keep])

    def hessian(self, faces: np.ndarray, MtM: np.ndarray, sigma: np.ndarray,
                explicit: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """``(b,n*n)`` for the faces ``faces (b,)`` with ``MtM (b,9)`` and ``sigma (b,)``;
        ``explicit`` receives positions into ``faces``."""
        inv = self.inv[faces]
        out = None
        if len(self.grams) == 1 and not self.rare[faces].any():
            G = next(iter(self.grams.values()))
            return (MtM @ G) / (sigma**2)[:, None]
        for u, G in self.grams.items():
            grp = np.flatnonzero(inv == u)
            if grp.size == 0:
                continue
            if out is None:
                out = np.empty((len(faces), G.shape[1]))
            out[grp] = (MtM[grp] @ G) / (sigma[grp] ** 2)[:, None]
        rare = np.flatnonzero(self.rare[faces])
        if rare.size:
            h = explicit(rare)
            if out is None:
                out = np.empty((len(faces), h.shape[1]))
            out[rare] = h
        return out


def gram_product(J: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(B,n,n)``: ``sum_k w[b,k] J[b,k]' J[b,k]`` of Jacobians ``J (B,k,2,n)``, ``w (B,k)``."""
    B, k, _, n = J.shape
    JwT = np.ascontiguousarray((J * w[:, :, None, None]).reshape(B, 2 * k, n).transpose(0, 2, 1))
    return np.matmul(JwT, J.reshape(B, 2 * k, n))


def left_multiply(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``(B,k,2,n)``: ``M[b] @ X[b,k]`` for ``M (B,2,3)``, ``X (B,k,3,n)`` or ``(k,3,n)`` (three
    broadcast products: faster than a stacked matmul of tiny matrices)."""
    Xb = X[None] if X.ndim == 3 else X
    return (M[:, None, :, 0, None] * Xb[:, :, None, 0] + M[:, None, :, 1, None] * Xb[:, :, None, 1]
            + M[:, None, :, 2, None] * Xb[:, :, None, 2])


def batch_coefficient_system(batch: BatchState, slots: Slots, block: str,
                             sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``coefficient_system`` for every face: ``H (B,n,n)``, ``g (B,n)`` of the ``block``
    (``"identity"`` or ``"expression"``) with everything else fixed; the caller adds its prior."""
    cache = slots.cache
    B = len(batch)
    a, e = batch.identity, batch.expression
    none = np.zeros((B, 0))
    M = batch.camera.matrix
    t = batch.camera.translation
    s2 = sigma**2
    if block == "identity":
        base_f = batch_points(cache, slots.rows_f, np.zeros_like(a), e)
        base_c = batch_points(cache, slots.rows_c, np.zeros_like(a), e)
        basis = cache.identity
    else:
        base_f = batch_points(cache, slots.rows_f, a, none)
        base_c = batch_points(cache, slots.rows_c, a, none)
        basis = cache.expression
    Mt = M.transpose(0, 2, 1)
    y_f = (slots.L_f - np.matmul(base_f, Mt) - t[:, None]) * (slots.w_f / s2[:, None])[..., None]
    y_c = (slots.L_c - np.matmul(base_c, Mt) - t[:, None]) * (slots.w_c / s2[:, None])[..., None]
    n = basis.shape[2]
    kf, m = slots.rows_f.size, slots.rows_c.shape[1]
    Bf = basis[slots.rows_f].reshape(3 * kf, n)
    g = (Bf.T @ np.matmul(y_f, M).reshape(B, 3 * kf).T).T
    Bc = basis[slots.rows_c].reshape(B, 3 * m, n) if m else np.zeros((B, 0, n))
    if m:
        g += np.matmul(np.matmul(y_c, M).reshape(B, 1, 3 * m), Bc)[:, 0]
    Hc = gram_product(left_multiply(M, Bc.reshape(B, m, 3, n)), slots.w_c / s2[:, None])
    Bf4 = basis[slots.rows_f]
    if block == "identity":
        MtM = np.matmul(Mt, M).reshape(B, 9)

        def explicit(grp: np.ndarray) -> np.ndarray:
            J = left_multiply(M[grp], Bf4)
            return gram_product(J, slots.w_f[grp] / s2[grp, None]).reshape(len(grp), n * n)

        pg = PatternGram(slots.rows_f, slots.w_f, lambda r, w: cache.gram(r, w).reshape(9, n * n))
        Hf = pg.hessian(np.arange(B), MtM, sigma, explicit).reshape(B, n, n)
    else:
        Hf = gram_product(left_multiply(M, Bf4), slots.w_f / s2[:, None])
    return Hf + Hc, g


def rotation_from_quaternion(qv: np.ndarray) -> np.ndarray:
    """``(B,3,3)`` rotations of unit quaternions ``qv (B,4)`` ``(w, x, y, z)``."""
    w, x, y, z = (qv / np.linalg.norm(qv, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], 1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], 1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1),
    ], 1)
