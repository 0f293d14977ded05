"""Fit a morphable model to the 2D landmarks of one photo (``fit``) or several (``fit_multi``).

The fitter is a list of stages plus a stopping rule. Each iteration runs, per view, a camera
stage, a contour stage and an expression stage, then the identity stage over all views (one
identity is shared), then an optional refine stage (joint Gauss-Newton over cameras and
coefficients); it stops when the relative change of the coefficients falls below ``tolerance``
or after ``max_iterations`` (coordinate descent as in the seed report, with a joint refinement).
Each stage is a plugin, chosen by name::

    result = igl_face.fit(landmarks, image_size=(w, h), contour="convex-hull", refine=None)
    result.camera.project(result.vertices)   # (N,2) pixels
    result.mesh                              # a Mesh carrying its ModelInstance (for Face IK)
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from igl_face.errors import LandmarkError, ModelError
from igl_face.fitting.driver import DEFAULT_STAGES, StageSpec, _projected, make_fitter
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.outline import contour_landmarks, fixed_correspondences
from igl_face.fitting.result import FitResult, MultiFitResult
from igl_face.fitting.state import FitState, fit_cache
from igl_face.plugin import Plugin
from igl_face.threads import single_blas_thread


# ---- validation -----------------------------------------------------------------------------
def _image_size(size: Any, name: str) -> tuple[int, int] | None:
    if size is None:
        return None
    try:
        w, h = (int(v) for v in size)
        ok = all(float(v) == int(v) for v in size)
    except (TypeError, ValueError):
        raise LandmarkError(f"{name}: image_size must be (width, height) in pixels, got {size!r}") from None
    if not ok or w <= 0 or h <= 0:
        raise LandmarkError(f"{name}: image_size must be positive integers (width, height), got {size!r}")
    return w, h


def _check_model(model: Any) -> MorphableModel:
    if model is None:
        from igl_face.fitting.model_io import load_model

        return load_model("sfm")
    if isinstance(model, str):
        from igl_face.fitting.model_io import load_model

        return load_model(model)
    if not isinstance(model, MorphableModel):
        raise ModelError(f"fit: model must be a MorphableModel or a model name, got {type(model).__name__}")
    mapped = int((model.landmark_vertices >= 0).sum())
    if mapped < 4:
        raise ModelError(
            f"model '{model.name}': only {mapped} of the 68 landmarks map to model vertices; "
            "the landmark mapping does not match the model (at least 4 are needed)"
        )
    return model


def initial_state(
    landmarks: Any, image_size: Any, model: MorphableModel, *, name: str = "landmarks",
    weights: Any = None,
) -> FitState:
    """The starting ``FitState`` of one view (mean shape, no camera), after validating the input.

    ``weights (68,)``: each landmark's confidence, >= 0 (None: 1 each), for example a detector's
    per-point confidence; the energy weighs each landmark's squared residual by it. Raises
    ``LandmarkError`` for a wrong shape, infinite values, bad weights, fewer than 4 usable
    landmarks with model vertices, or landmarks that are (nearly) collinear.
    """
    from igl_face.fitting.landmarks import as_landmarks

    L = as_landmarks(landmarks, name=name)
    L[~np.isfinite(L).all(axis=1)] = np.nan
    L.setflags(write=False)
    size = _image_size(image_size, name)
    corr = fixed_correspondences(model)
    conf = _confidence(weights, name)
    usable = np.isfinite(L[:, 0]) & (corr >= 0) & (conf > 0)
    k = int(usable.sum())
    if k < 4:
        raise LandmarkError(
            f"{name}: only {k} usable landmarks (given and mapped to the model '{model.name}'); "
            "at least 4 are needed to fit a camera"
        )
    X = L[usable] - L[usable].mean(axis=0)
    sv = np.sqrt(np.maximum(np.linalg.eigvalsh(X.T @ X), 0.0))[::-1]  # singular values of X
    if sv[0] == 0 or sv[1] <= 1e-6 * sv[0]:
        raise LandmarkError(f"{name}: the {k} usable landmarks are collinear; a camera cannot be fitted")
    P = model.mean[corr[usable]]
    P = P - P.mean(axis=0)
    ev3 = np.linalg.eigvalsh(P.T @ P)  # squared singular values, ascending
    if ev3[1] <= 1e-18 * ev3[2]:
        raise ModelError(
            f"model '{model.name}': the model vertices of the {k} usable landmarks are collinear"
        )
    weights = np.where(usable, conf, 0.0)
    corr = np.where(usable, corr, -1)
    c = contour_landmarks()
    corr[c] = -1
    # outline landmarks have no vertex yet: their weight holds the confidence until a contour stage
    weights[c] = np.where(np.isfinite(L[c, 0]), conf[c], 0.0)
    p, q = model.n_identity, model.n_expression
    return FitState(model, L, size, None, np.zeros(p), np.zeros(q), corr, weights)


def _confidence(weights: Any, name: str) -> np.ndarray:
    if weights is None:
        return np.ones(68)
    try:
        w = np.array(weights, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise LandmarkError(f"{name}: weights must be 68 numbers >= 0") from None
    if w.size != 68 or not np.isfinite(w).all() or (w < 0).any():
        raise LandmarkError(f"{name}: weights must be 68 finite numbers >= 0 (got {w.size} values)")
    if not (w > 0).any():
        raise LandmarkError(f"{name}: every landmark weight is 0")
    return w


def _result(s: FitState, iterations: int, converged: bool, history: Sequence[dict],
            stages: Mapping[str, Plugin | None], timings: Mapping[str, float]) -> FitResult:
    proj = _projected(s)
    res = np.linalg.norm(proj - s.landmarks, axis=1)
    corr = s.correspondences.copy()
    corr[~np.isfinite(res)] = -1
    for a in (proj, res, corr, s.identity, s.expression):
        a.setflags(write=False)
    return FitResult(
        model=s.model, identity=s.identity, expression=s.expression, camera=s.camera,
        landmarks=s.landmarks, correspondences=corr, projected=proj, residuals=res,
        iterations=iterations, converged=converged, history=tuple(history),
        image_size=s.image_size, stages=stages, timings=timings,
    )


# ---- the public functions -------------------------------------------------------------------
def fit(
    landmarks: Any,
    image_size: tuple[int, int] | None = None,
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
    weights: Any = None,
    loss: str = "squared",
    loss_scale: float | None = None,
) -> FitResult:
    """Fit the morphable model to the 68 ibug landmarks of one photo.

    Parameters
    ----------
    landmarks : (68,2) array_like pixels (NaN rows: missing), or a landmark file path
    image_size : (width, height) of the photo in pixels (recorded, used for checks), or None
    model : a ``MorphableModel``, a model name, or None for the Surrey Face Model (``"sfm"``)
    camera, contour, expression, identity, refine : stage plugin names (``igl-face plugins``),
        ``(name, params)`` or plugin instances; ``expression=None`` follows the model's expression
        kind, ``refine=None`` (or ``"none"``) turns the joint refinement off
    max_iterations, tolerance : the stopping rule: the relative change of the coefficients
        (identity and expressions together) between iterations; 1e-2 moves the Surrey Face
        Model's vertices by about 0.01 mm from the fully converged fit
    noise, noise_px : the landmark noise for every stage that has it (a fraction of the model's
        eye-corner distance, or pixels)
    weights : (68,) float >= 0, each landmark's confidence (a detector's, ``Detection.
        ibug68_confidence()``), multiplying its term of the energy; None: 1 each
    loss : ``"squared"``, ``"huber"`` or ``"tukey"``: the robust losses lower the weight of
        landmarks whose residual is large against the others' (outliers, a detector's misses), by
        iteratively reweighted least squares (``robust_weights``); ``loss_scale`` their threshold

    Returns
    -------
    FitResult
    """
    t0 = time.perf_counter()
    model = _check_model(model)
    fitter = make_fitter(
        model, camera=camera, contour=contour, expression=expression, identity=identity,
        refine=refine, max_iterations=max_iterations, tolerance=tolerance, noise=noise,
        noise_px=noise_px, loss=loss, loss_scale=loss_scale,
    )
    state = initial_state(landmarks, image_size, model, weights=weights)
    fit_cache(model)
    with single_blas_thread():
        (state,), history, converged, times = fitter.run([state])
    times["total"] = time.perf_counter() - t0
    return _result(state, len(history), converged, history, fitter.stages, times)


def fit_multi(
    landmarks_list: Sequence[Any],
    image_sizes: Sequence[tuple[int, int] | None] | None = None,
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
    weights_list: Sequence[Any] | None = None,
    loss: str = "squared",
    loss_scale: float | None = None,
) -> MultiFitResult:
    """Fit one identity shared by several photos of one person, with a camera and an expression
    per photo. Arguments as ``fit``; ``landmarks_list``, ``image_sizes`` and ``weights_list`` (each
    entry as ``fit``'s ``weights``) have one entry per photo.
    """
    t0 = time.perf_counter()
    if isinstance(landmarks_list, (str, np.ndarray)) or len(landmarks_list) == 0:
        raise LandmarkError("fit_multi: landmarks_list must be a non-empty list, one entry per photo")
    n = len(landmarks_list)
    sizes = [None] * n if image_sizes is None else list(image_sizes)
    if len(sizes) != n:
        raise LandmarkError(f"fit_multi: {n} landmark sets but {len(sizes)} image sizes")
    model = _check_model(model)
    fitter = make_fitter(
        model, camera=camera, contour=contour, expression=expression, identity=identity,
        refine=refine, max_iterations=max_iterations, tolerance=tolerance, noise=noise,
        noise_px=noise_px, loss=loss, loss_scale=loss_scale,
    )
    wl = [None] * n if weights_list is None else list(weights_list)
    if len(wl) != n:
        raise LandmarkError(f"fit_multi: {n} landmark sets but {len(wl)} weight sets")
    states = [initial_state(lm, sz, model, name=f"landmarks[{i}]", weights=w)
              for i, (lm, sz, w) in enumerate(zip(landmarks_list, sizes, wl, strict=False))]
    fit_cache(model)
    with single_blas_thread():
        states, history, converged, times = fitter.run(states)
    times["total"] = time.perf_counter() - t0
    views = tuple(_result(s, len(history), converged, history, fitter.stages, times) for s in states)
    return MultiFitResult(states[0].identity, views, len(history), converged, tuple(history), times)
