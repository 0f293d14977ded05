"""Joint Gauss-Newton refinement of many independent scaled-orthographic views at once.

The batched form of the ``gauss-newton`` refine stage's single-view iteration: per face the same
Levenberg-Marquardt damped Gauss-Newton steps on the MAP energy over the camera (left rotation
vector, log-scale, translation), identity and expression, with the bounded expression step by a
Schur complement and an active set. Every face keeps its own damping, step count and stopping
decision: each face's whole iteration runs in one compiled loop (``igl_face.fitting.gn_kernel``),
from the batch's slots and the memoised Gram tensors of its missing-landmark patterns, so the
result equals the single-face iteration's and no face waits for another.
"""

from __future__ import annotations

import numpy as np

from igl_face.fitting.batch_algebra import PatternGram, Slots, batch_noise_pixels
from igl_face.fitting.batch_state import BatchCamera, BatchState
from igl_face.fitting.gn_kernel import refine_faces, symmetrised_gram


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
    sigma = batch_noise_pixels(batch, noise, noise_px)
    lam = 1.0 if model.expression_kind == "pca" else float(blendshape_regularisation)
    prior = np.concatenate([np.ones(p), np.full(q, lam)])
    lo, hi = model.expression_bounds[:, 0].copy(), model.expression_bounds[:, 1].copy()
    bounded = bool(q and np.isfinite(model.expression_bounds).any())
    cam = batch.camera
    R, s, t = cam.rotation.copy(), cam.scale.astype(np.float64), cam.translation.copy()
    x = np.ascontiguousarray(np.concatenate([batch.identity, batch.expression], 1), np.float64)
    # the fixed landmarks' Gram tensor per weight pattern; faces of a rare pattern sum them directly
    pg = PatternGram(sl.rows_f, sl.w_f, cache.coefficient_gram)
    keys = sorted(pg.grams)
    Gs = (np.stack([symmetrised_gram(pg.grams[u], c) for u in keys]) if keys
          else np.zeros((0, 6, c * (c + 1) // 2)))
    slot = np.full(int(pg.inv.max()) + 1 if len(pg.inv) else 1, -1, np.int64)
    slot[keys] = np.arange(len(keys))
    pattern = np.where(pg.rare, -1, slot[pg.inv]).astype(np.int64)
    steps = np.zeros(B, np.int64)
    energy = np.zeros(B)
    done = np.zeros(B, bool)

    def arr(v: np.ndarray, dtype: type = np.float64) -> np.ndarray:
        return np.ascontiguousarray(v, dtype)

    refine_faces(arr(cache.coefficients[sl.rows_f]), arr(cache.mean[sl.rows_f]), arr(sl.w_f), arr(sl.L_f),
                 cache.coefficients, cache.mean, arr(sl.rows_c, np.int64), arr(sl.w_c), arr(sl.L_c),
                 pattern, Gs, arr(sigma), prior, p, lo, hi, bounded, R, s, t, x, int(max_steps),
                 float(tolerance), steps, energy, done)
    diag = {**batch.diagnostics, "refine_steps": steps, "energy": energy, "refine_converged": done}
    return batch.replace(camera=BatchCamera(s, R, t), identity=x[:, :p].copy(), expression=x[:, p:].copy(),
                         diagnostics=diag)

