"""Fit many independent faces at once (``fit_batch``), vectorised across faces.

One fit of the Surrey Face Model is a ~100 x 75 least-squares problem: fitting faces one by one
spends most of the time in the overhead of numpy calls. ``fit_batch`` runs the same fitter
(``igl_face.fitting.driver.Fitter``: the same stages, stopping rule and per-face decisions) on a
``BatchState`` of many faces, each stage through its batched form (``run_batch``), so that every
numpy call handles the whole batch: stacked Jacobians and Gram-tensor Hessians, batched solves and
active sets, outline correspondences by index arithmetic. A face that converges leaves the batch
at its own iteration; a face whose input is rejected or that a stage cannot fit gets a status and
a message, and never spoils the others::

    res = igl_face.fit_batch(landmarks, image_sizes)      # (B,68,2), (B,2)
    res.identity, res.quaternion, res.rms_residual_px, res.status
    res.result(i)                                          # face i as the usual FitResult

The result of each face equals ``fit`` on it (to rounding: about 1e-12 relative).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from igl_face.errors import LandmarkError
from igl_face.fitting.api import _check_model
from igl_face.fitting.batch_algebra import NotVectorisable, Slots
from igl_face.fitting.batch_result import BatchFitResult
from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.driver import DEFAULT_STAGES, Fitter, StageSpec, make_fitter
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.outline import contour_landmarks, fixed_correspondences
from igl_face.fitting.state import fit_cache
from igl_face.threads import single_blas_thread


# ---- input ----------------------------------------------------------------------------------
def initial_batch(landmarks: np.ndarray, image_sizes: Any, model: MorphableModel,
                  names: Sequence[str] | None = None) -> tuple[BatchState, np.ndarray]:
    """The starting ``BatchState`` (mean shape, no camera) and ``(B,) object`` messages (None for
    a valid face): the checks of ``initial_state``, for every face at once."""
    try:
        L = np.array(landmarks, dtype=np.float64)
    except (TypeError, ValueError):
        raise LandmarkError("fit_batch: landmarks must be a (B,68,2) array of pixel coordinates, got "
                            f"{type(landmarks).__name__}") from None
    if L.ndim != 3 or L.shape[1:] != (68, 2):
        raise LandmarkError(f"fit_batch: landmarks must be (B,68,2) pixels, got shape {L.shape}")
    B = L.shape[0]
    names = [f"landmarks[{i}]" for i in range(B)] if names is None else list(names)
    if len(names) != B:
        raise LandmarkError(f"fit_batch: {len(names)} names for {B} faces")
    msg = np.full(B, None, object)

    def reject(mask: np.ndarray, text: Any) -> None:
        for i in np.flatnonzero(mask & (msg == None)):  # noqa: E711 (object array)
            msg[i] = text(i)

    inf = np.isinf(L).any(2)
    reject(inf.any(1), lambda i: f"{names[i]}: infinite coordinates at point(s) "
           f"{(np.flatnonzero(inf[i]) + 1).tolist()[:10]} (use NaN for a missing point)")
    L[~np.isfinite(L).all(2)] = np.nan
    if image_sizes is None:
        sizes = np.zeros((B, 2), np.int64)
    else:
        try:
            S = np.array(image_sizes, dtype=np.float64)
        except (TypeError, ValueError):
            raise LandmarkError(f"fit_batch: image_sizes must be ({B},2) (width, height), got "
                                f"{type(image_sizes).__name__}") from None
        if S.shape != (B, 2):
            raise LandmarkError(f"fit_batch: image_sizes must be ({B},2) (width, height), got {S.shape}")
        good = np.isfinite(S).all(1) & (S > 0).all(1) & (np.round(S) == S).all(1)
        reject(~good, lambda i: f"{names[i]}: image_size must be positive integers (width, height), "
               f"got {tuple(int(v) if np.isfinite(v) and v == int(v) else float(v) for v in S[i])!r}")
        sizes = np.where(good[:, None], np.nan_to_num(S), 0).astype(np.int64)
    corr0 = fixed_correspondences(model)
    usable = np.isfinite(L[:, :, 0]) & (corr0 >= 0)
    k = usable.sum(1)
    reject(k < 4, lambda i: f"{names[i]}: only {k[i]} usable landmarks (given and mapped to the model "
           f"'{model.name}'); at least 4 are needed to fit a camera")
    u = usable.astype(np.float64)
    cnt = np.maximum(k, 1)[:, None]
    X = np.where(usable[..., None], L, 0.0)
    X = np.where(usable[..., None], X - X.sum(1)[:, None] / cnt[:, None], 0.0)
    ev = np.linalg.eigvalsh(X.transpose(0, 2, 1) @ X)
    sv = np.sqrt(np.maximum(ev, 0.0))[:, ::-1]
    reject((sv[:, 0] == 0) | (sv[:, 1] <= 1e-6 * sv[:, 0]),
           lambda i: f"{names[i]}: the {k[i]} usable landmarks are collinear; a camera cannot be fitted")
    P = model.mean[np.maximum(corr0, 0)][None] * u[..., None]
    P = np.where(usable[..., None], P - P.sum(1)[:, None] / cnt[:, None], 0.0)
    ev3 = np.linalg.eigvalsh(P.transpose(0, 2, 1) @ P)
    reject(ev3[:, 1] <= 1e-18 * ev3[:, 2], lambda i: f"model '{model.name}': the model vertices of the "
           f"{k[i]} usable landmarks are collinear")
    corr = np.where(usable, corr0[None], -1)
    corr[:, contour_landmarks()] = -1
    p, q = model.n_identity, model.n_expression
    batch = BatchState(model, L, sizes, None, np.zeros((B, p)), np.zeros((B, q)), corr, u)
    return batch, msg


# ---- the iteration --------------------------------------------------------------------------
def _active_rms(b: BatchState) -> np.ndarray:
    """``(B,)`` rms pixel residual over each face's active landmarks (the history's value)."""
    if len(b) == 0:
        return np.zeros(0)
    try:
        sl = Slots(b)
        Pf, Pc = sl.points(b.identity, b.expression)
        P = np.concatenate([Pf, Pc], 1)
        L = np.concatenate([sl.L_f, sl.L_c], 1)
        w = np.concatenate([sl.w_f, sl.w_c], 1) > 0
    except NotVectorisable:
        from igl_face.fitting.batch_algebra import batch_points

        w = (b.correspondences >= 0) & (b.weights > 0)
        rows = fit_cache(b.model).row_of[np.maximum(b.correspondences, 0)]
        P = batch_points(fit_cache(b.model), rows, b.identity, b.expression)
        L = np.nan_to_num(b.landmarks)
    d = b.camera.project(P) - L
    r2 = np.where(w, (d * d).sum(2), 0.0)
    return np.sqrt(r2.sum(1) / np.maximum(w.sum(1), 1))


def _coefficients(b: BatchState) -> np.ndarray:
    return np.concatenate([b.identity, b.expression], 1)


class _Run:
    """The faces still iterating (``idx`` into the block) and their sub-batch."""

    def __init__(self, block: BatchState) -> None:
        self.block = block
        self.idx = np.flatnonzero(~block.failed)

    def stage(self, sub: BatchState, kind: str, plugin: Any) -> BatchState:
        """Run one stage; faces it fails (or leaves non-finite) are written back and dropped."""
        out = plugin.run_batch(sub)
        self.kept = np.arange(len(out))
        bad = out.failed
        finite = np.isfinite(out.identity).all(1) & np.isfinite(out.expression).all(1)
        if out.camera is not None:
            finite &= np.isfinite(out.camera.matrix).all(axis=(1, 2))
            finite &= np.isfinite(out.camera.translation).all(1)
        nf = ~finite & ~bad
        if nf.any():
            out = out.with_errors(nf, f"{kind} stage '{plugin.name}': the fit became non-finite")
            bad = out.failed
        if bad.any():
            self.block = self.block.put(self.idx[bad], out.take(np.flatnonzero(bad)))
            keep = np.flatnonzero(~bad)
            self.idx = self.idx[keep]
            self.kept = keep
            out = out.take(keep)
        return out


def run_fitter(fitter: Fitter, block: BatchState) -> tuple[BatchState, np.ndarray, np.ndarray,
                                                          np.ndarray, np.ndarray, dict[str, float]]:
    """``Fitter.run`` for every face of ``block``, each face stopping by the same rule as alone.

    Returns the final block, ``iterations (B,)``, ``converged (B,)``, the per-iteration change and
    rms residual ``(B, max_iterations)`` and the seconds per stage kind.
    """
    B = len(block)
    T = fitter.max_iterations
    iterations = np.zeros(B, np.int64)
    converged = np.zeros(B, bool)
    h_change = np.full((B, T), np.nan)
    h_rms = np.full((B, T), np.nan)
    times = dict.fromkeys(Fitter.KINDS, 0.0)
    prev = _coefficients(block)
    run = _Run(block)
    clock = time.perf_counter
    for it in range(T):
        if run.idx.size == 0:
            break
        t0 = clock()
        sub = run.block.take(run.idx).replace(iteration=it)
        linear = it == 0 or fitter.refine is None
        if linear:
            sub = run.stage(sub, "camera", fitter.camera)
        t1 = clock()
        before = sub
        sub = run.stage(sub, "contour", fitter.contour)
        t2 = clock()
        if it > 0 and not linear and len(sub):
            if run.kept.size != len(before):  # the contour stage failed some faces
                before = before.take(run.kept)
            rc = before.diagnostics.get("refine_converged")
            rc = np.zeros(len(sub), bool) if rc is None else np.array([bool(v) for v in rc], bool)
            settled = rc & (before.correspondences == sub.correspondences).all(1) & (
                before.weights == sub.weights).all(1)
            if settled.any():
                s = np.flatnonzero(settled)
                f = run.idx[s]
                h_change[f, it] = 0.0
                h_rms[f, it] = _active_rms(sub.take(s))
                iterations[f] = it + 1
                converged[f] = True
                run.block = run.block.put(f, sub.take(s))
                keep = np.flatnonzero(~settled)
                run.idx = run.idx[keep]
                sub = sub.take(keep)
        if linear and len(sub):
            sub = run.stage(sub, "expression", fitter.expression)
        t3 = clock()
        if linear and len(sub):
            sub = run.stage(sub, "identity", fitter.identity)
        t4 = clock()
        if fitter.refine is not None and len(sub):
            sub = run.stage(sub, "refine", fitter.refine)
        t5 = clock()
        for k, dt in zip(Fitter.KINDS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=False):
            times[k] += dt
        if len(sub) == 0:
            continue
        f = run.idx
        cur = _coefficients(sub)
        change = np.linalg.norm(cur - prev[f], axis=1) / np.maximum(np.linalg.norm(cur, axis=1), 1.0)
        prev[f] = cur
        h_change[f, it] = change
        h_rms[f, it] = _active_rms(sub)
        iterations[f] = it + 1
        run.block = run.block.put(f, sub)
        if it > 0:
            done = change < fitter.tolerance
            converged[f[done]] = True
            run.idx = f[~done]
    return run.block, iterations, converged, h_change, h_rms, times


# ---- the public function --------------------------------------------------------------------
def _block_result(fitter: Fitter, block: BatchState, msg: np.ndarray, iterations: np.ndarray,
                  converged: np.ndarray, h_change: np.ndarray, h_rms: np.ndarray,
                  times: dict[str, float]) -> BatchFitResult:
    B = len(block)
    model = block.model
    status = np.full(B, "ok", object)
    message = np.full(B, "", object)
    status[~converged] = "not-converged"
    message[~converged] = f"not converged after {fitter.max_iterations} iterations"
    failed = block.failed
    for i in np.flatnonzero(failed):
        status[i], message[i] = "failed", block.errors[i]
    for i in np.flatnonzero(msg != None):  # noqa: E711
        status[i], message[i] = "invalid", msg[i]
    good = (status == "ok") | (status == "not-converged")
    cam = block.camera
    nanv = np.full(B, np.nan)
    scale = nanv.copy() if cam is None else np.where(good, cam.scale, np.nan)
    rot = np.full((B, 3, 3), np.nan) if cam is None else np.where(good[:, None, None], cam.rotation, np.nan)
    tr = np.full((B, 2), np.nan) if cam is None else np.where(good[:, None], cam.translation, np.nan)
    affine = None
    if cam is not None and cam.affine is not None:
        affine = np.where(good[:, None, None], cam.affine, np.nan)
    ident = np.where(good[:, None], block.identity, np.nan)
    expr = np.where(good[:, None], block.expression, np.nan)
    corr = np.where(good[:, None], block.correspondences, -1)
    proj = np.full((B, 68, 2), np.nan)
    g = np.flatnonzero(good)
    if g.size:
        from igl_face.fitting.batch_algebra import batch_points

        cache = fit_cache(model)
        sub = block.take(g)
        rows = cache.row_of[np.maximum(sub.correspondences, 0)]
        P = batch_points(cache, rows, sub.identity, sub.expression)
        xy = sub.camera.project(P)
        proj[g] = np.where((sub.correspondences >= 0)[..., None], xy, np.nan)
    res = np.linalg.norm(proj - block.landmarks, axis=2)
    corr = np.where(np.isfinite(res), corr, -1)
    fin = np.isfinite(res)
    rms = np.sqrt(np.where(fin, res * res, 0.0).sum(1) / np.maximum(fin.sum(1), 1))
    rms[~fin.any(1)] = np.nan
    iters = np.where(good, iterations, 0)
    return BatchFitResult(
        model=model, identity=ident, expression=expr, scale=scale, rotation=rot, translation=tr,
        affine=affine, landmarks=block.landmarks, image_sizes=block.image_sizes, correspondences=corr,
        projected=proj, residuals=res, rms_residual_px=rms, iterations=iters, converged=converged & good,
        status=status.astype(str), message=message.astype(str), history_change=h_change, history_rms=h_rms,
        stages=fitter.stages, timings=times,
        cameras=None if cam is None or cam.objects is None else np.where(good, cam.objects, None),
    )


def fit_batch(
    landmarks: Any,
    image_sizes: Any = None,
    *,
    model: MorphableModel | str | None = None,
    camera: StageSpec = DEFAULT_STAGES["camera"],
    contour: StageSpec = DEFAULT_STAGES["contour"],
    expression: StageSpec = None,
    identity: StageSpec = DEFAULT_STAGES["identity"],
    refine: StageSpec = DEFAULT_STAGES["refine"],
    max_iterations: int = 10,
    tolerance: float = 1e-2,
    noise: float | None = None,
    noise_px: float | None = None,
    names: Sequence[str] | None = None,
    block_size: int = 256,
) -> BatchFitResult:
    """Fit the morphable model to each of ``B`` faces independently, vectorised across faces.

    Parameters
    ----------
    landmarks : (B,68,2) float pixels, NaN rows where a landmark is missing
    image_sizes : (B,2) (width, height) pixels, or None when unknown
    model, camera, contour, expression, identity, refine, max_iterations, tolerance, noise,
    noise_px : as ``fit`` (the same stages and stopping rule; each face stops on its own)
    names : (B,) labels used in the faces' messages (default ``landmarks[i]``)
    block_size : faces fitted together (memory grows with it, about 0.3 MB a face)

    Returns
    -------
    BatchFitResult : arrays over the faces; ``status``/``message`` say which faces were rejected
    or failed (their values are NaN), ``result(i)`` gives face ``i`` as a ``FitResult``.
    """
    t0 = time.perf_counter()
    model = _check_model(model)
    fitter = make_fitter(
        model, camera=camera, contour=contour, expression=expression, identity=identity,
        refine=refine, max_iterations=max_iterations, tolerance=tolerance, noise=noise,
        noise_px=noise_px,
    )
    if not (isinstance(block_size, (int, np.integer)) and block_size >= 1):
        raise LandmarkError(f"fit_batch: block_size must be an integer >= 1, got {block_size!r}")
    batch, msg = initial_batch(landmarks, image_sizes, model, names)
    fit_cache(model)
    parts = []
    with single_blas_thread():
        for lo in range(0, max(len(batch), 1), block_size):
            sel = np.arange(lo, min(lo + block_size, len(batch)))
            block = batch.take(sel)
            bad = msg[sel] != None  # noqa: E711
            if bad.any():
                block = block.with_errors(bad, [str(m) for m in msg[sel][bad]])
            out = run_fitter(fitter, block)
            parts.append(_block_result(fitter, out[0], msg[sel], *out[1:]))
    result = BatchFitResult.concatenate(parts)
    times = dict(result.timings)
    times["total"] = time.perf_counter() - t0
    return BatchFitResult(**{**result.__dict__, "timings": times})
