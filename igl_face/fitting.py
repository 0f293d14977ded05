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

import contextlib
import functools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igl_face.camera import Camera
from igl_face.errors import LandmarkError, ModelError, PluginError
from igl_face.model import MorphableModel
from igl_face.plugin import Plugin
from igl_face.registry import registry
from igl_face.stages import FitState, contour_landmarks, fit_cache, fixed_correspondences

StageSpec = str | Plugin | tuple[str, Mapping[str, Any]] | None

_CONTROLLER: Any = None


def _single_thread() -> contextlib.AbstractContextManager:
    """One BLAS thread for the small dense algebra of a fit (many threads are far slower here)."""
    global _CONTROLLER
    try:
        if _CONTROLLER is None:
            from threadpoolctl import ThreadpoolController

            _CONTROLLER = ThreadpoolController()
        return _CONTROLLER.limit(limits=1, user_api="blas")
    except Exception:  # threadpoolctl missing or unable to inspect the BLAS: run as is
        return contextlib.nullcontext()


@dataclass(frozen=True, eq=False)
class FitResult:
    """The fit of one view.

    Attributes
    ----------
    model : the morphable model
    identity : (p,) float64, expression : (q,) float64 coefficients
    camera : ``Camera``; ``camera.project(points (k,3)) -> (k,2)`` pixels in the image's frame
    landmarks : (68,2) float64 input landmarks (NaN: missing)
    correspondences : (68,) int64 model vertex of each landmark in the final fit, -1 where none
    projected : (68,2) float64 projections of those vertices, NaN where there is none
    residuals : (68,) float64 pixel distance landmark-projection, NaN where unused
    iterations : int, converged : bool
    history : per-iteration diagnostics (residual in pixels, correspondences used, change, time)
    image_size : (w, h) or None
    stages : the stage plugins used, by kind
    timings : seconds spent, total and per stage kind
    """

    model: MorphableModel
    identity: np.ndarray
    expression: np.ndarray
    camera: Camera
    landmarks: np.ndarray
    correspondences: np.ndarray
    projected: np.ndarray
    residuals: np.ndarray
    iterations: int
    converged: bool
    history: tuple[dict[str, Any], ...]
    image_size: tuple[int, int] | None
    stages: Mapping[str, Plugin | None] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)

    @functools.cached_property
    def vertices(self) -> np.ndarray:
        """``(N,3) float64`` fitted shape in model space (identity and expression applied)."""
        V = self.model.shape(self.identity, self.expression)
        V.setflags(write=False)
        return V

    @property
    def mesh(self):  # noqa: ANN201
        """The fitted shape as a ``Mesh`` carrying its ``ModelInstance`` (for Face IK)."""
        return self.model.mesh(self.identity, self.expression)

    @property
    def instance(self):  # noqa: ANN201
        """The ``ModelInstance`` (model and coefficients)."""
        return self.model.instance(self.identity, self.expression)

    @property
    def rms_residual(self) -> float:
        """Root mean square of the finite residuals, in pixels."""
        r = self.residuals[np.isfinite(self.residuals)]
        return float(np.sqrt(np.mean(r * r))) if r.size else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description (camera, coefficients, residuals, history, timings)."""
        yaw, pitch, roll = self.camera.euler_angles

        def nan_list(a: np.ndarray) -> list:
            return [None if not np.isfinite(x) else float(x) for x in np.ravel(a)]

        return {
            "model": self.model.name,
            "image_size": list(self.image_size) if self.image_size else None,
            "camera": {**self.camera.to_dict(), "yaw": yaw, "pitch": pitch, "roll": roll},
            "identity": self.identity.tolist(),
            "expression": dict(zip(self.model.expression_names, self.expression.tolist(), strict=False)),
            "landmarks": [nan_list(p) for p in self.landmarks],
            "correspondences": self.correspondences.tolist(),
            "projected": [nan_list(p) for p in self.projected],
            "residuals": nan_list(self.residuals),
            "rms_residual_px": self.rms_residual,
            "iterations": self.iterations,
            "converged": self.converged,
            "history": list(self.history),
            "stages": {
                k: (None if s is None else {"name": s.name, "params": _json_params(s)})
                for k, s in self.stages.items()
            },
            "timings": dict(self.timings),
        }


@dataclass(frozen=True, eq=False)
class MultiFitResult:
    """A joint fit of several photos of one person: one identity, a camera and expression each.

    ``views`` holds one ``FitResult`` per photo (all with the same ``identity``).
    """

    identity: np.ndarray
    views: tuple[FitResult, ...]
    iterations: int
    converged: bool
    history: tuple[dict[str, Any], ...]
    timings: Mapping[str, float] = field(default_factory=dict)

    @property
    def model(self) -> MorphableModel:
        return self.views[0].model

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description: the shared identity and each view's fit."""
        views = []
        for v in self.views:
            d = v.to_dict()
            d.pop("identity")
            d.pop("history")
            views.append(d)
        return {
            "model": self.model.name,
            "identity": self.identity.tolist(),
            "views": views,
            "iterations": self.iterations,
            "converged": self.converged,
            "history": list(self.history),
            "timings": dict(self.timings),
        }


def _json_params(p: Plugin) -> dict[str, Any]:
    out = {}
    for k, v in p.get_params().items():
        out[k] = v if v is None or isinstance(v, (bool, int, float, str)) else repr(v)
    return out


class Fitter:
    """Stages of each kind plus the stopping rule; ``run`` fits one or several views.

    Without a refine stage every iteration runs camera, contour, expression and identity
    (coordinate descent). With one, the first iteration runs them all as its starting point and
    later iterations run contour and refine only: the joint refinement already minimises the
    energy over camera and coefficients, so the alternating stages could only move away from it.

    Parameters
    ----------
    camera, contour, expression, identity : a stage of that kind (a plugin instance)
    refine : a refine stage, or None for none
    max_iterations : int >= 1, tolerance : float > 0 on the relative change of the coefficients
    loss : ``"squared"`` (least squares), ``"huber"`` or ``"tukey"`` (robust to outlier landmarks,
        by iteratively reweighted least squares: after each contour stage every landmark's
        weight is its confidence times ``robust_weights`` of its current residual)
    loss_scale : the robust loss's threshold in units of the residual scale (None: 1.345 for
        Huber, 4.685 for Tukey, 95% efficiency under Gaussian noise)
    """

    KINDS = ("camera", "contour", "expression", "identity", "refine")

    def __init__(
        self,
        *,
        camera: Plugin,
        contour: Plugin,
        expression: Plugin,
        identity: Plugin,
        refine: Plugin | None,
        max_iterations: int = 10,
        tolerance: float = 1e-2,
        loss: str = "squared",
        loss_scale: float | None = None,
    ) -> None:
        self.camera = camera
        self.contour = contour
        self.expression = expression
        self.identity = identity
        self.refine = refine
        self.max_iterations = max_iterations
        self.tolerance = tolerance
        self.loss = loss
        self.loss_scale = loss_scale

    @property
    def stages(self) -> dict[str, Plugin | None]:
        return {k: getattr(self, k) for k in self.KINDS}

    def run(self, states: Sequence[FitState]) -> tuple[tuple[FitState, ...], list[dict], bool, dict]:
        """Iterate the stages on ``states`` (one per view); returns states, history, converged,
        timings."""
        states = tuple(states)
        # a landmark's weight is its confidence (initial_state) times its robust weight; contour
        # stages reset the outline weights, so both are re-applied after every contour stage
        confidence = tuple(s.weights.copy() for s in states)
        unit = tuple(np.where(c > 0, 1.0, 0.0) for c in confidence)
        times = dict.fromkeys(self.KINDS, 0.0)
        history: list[dict] = []
        prev = _coefficients(states)
        converged = False
        clock = time.perf_counter
        for it in range(self.max_iterations):
            t0 = clock()
            states = tuple(s.replace(iteration=it) for s in states)
            linear = it == 0 or self.refine is None
            if linear:
                states = tuple(self.camera.run(s) for s in states)
            t1 = clock()
            before = states
            states = tuple(self.contour.run(s.replace(weights=u)) for s, u in zip(states, unit, strict=True))
            states = tuple(self._reweight(s, c) for s, c in zip(states, confidence, strict=True))
            t2 = clock()
            if it > 0 and not linear and all(_settled(a, b) for a, b in zip(before, states, strict=True)):
                # the refine stage has converged for exactly these correspondences: a fixed point
                times["contour"] += t2 - t0
                history.append(_diagnostics(states, it, 0.0, t2 - t0))
                converged = True
                break
            if linear:
                states = tuple(self.expression.run(s) for s in states)
            t3 = clock()
            if linear:
                states = tuple(self.identity.run(states))
            t4 = clock()
            if self.refine is not None:
                states = tuple(self.refine.run(states))
            t5 = clock()
            for k, dt in zip(self.KINDS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=False):
                times[k] += dt
            cur = _coefficients(states)
            change = float(np.linalg.norm(cur - prev) / max(float(np.linalg.norm(cur)), 1.0))
            prev = cur
            history.append(_diagnostics(states, it, change, t5 - t0))
            if it > 0 and change < self.tolerance:
                converged = True
                break
        return states, history, converged, times


    def _reweight(self, s: FitState, confidence: np.ndarray) -> FitState:
        """``s`` with each landmark's weight times its confidence and its robust weight."""
        factor = confidence.copy()
        if self.loss != "squared" and s.camera is not None:
            from igl_face.stages import noise_pixels

            r = _residuals(s)
            ok = (s.correspondences >= 0) & (s.weights > 0) & np.isfinite(r)
            # the residual scale's floor: 1% of the eye-corner distance, so that near-exact
            # landmarks do not make every ordinary residual an outlier
            factor[ok] *= robust_weights(r[ok], self.loss, noise_pixels(s, 0.01), self.loss_scale)
        return s.replace(weights=s.weights * factor)


def robust_weights(r: np.ndarray, loss: str, floor: float, k: float | None = None) -> np.ndarray:
    """``(n,)`` iteratively-reweighted-least-squares weights of residuals ``r (n,)`` (pixels).

    The residual scale is ``1.4826 * median(|r|)`` (the normalised median absolute deviation, robust
    to half the points being outliers), at least ``floor`` pixels. With ``u = |r| / (k * scale)``:
    Huber ``min(1, 1/u)`` (quadratic inside, linear outside; Huber 1964), Tukey's biweight
    ``(1 - u^2)^2`` for ``u < 1``, else 0 (outliers get no weight; Beaton and Tukey 1974).
    ``k`` defaults to 1.345 (Huber) or 4.685 (Tukey).
    """
    r = np.abs(np.asarray(r, np.float64))
    if r.size == 0:
        return np.ones(0)
    scale = max(1.4826 * float(np.median(r)), float(floor), 1e-9)
    if loss == "huber":
        u = r / ((1.345 if k is None else k) * scale)
        return np.minimum(1.0, 1.0 / np.maximum(u, 1e-12))
    if loss == "tukey":
        u = r / ((4.685 if k is None else k) * scale)
        return np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
    raise PluginError(f"fit: loss must be 'squared', 'huber' or 'tukey', not {loss!r}")


def _settled(before: FitState, after: FitState) -> bool:
    """The contour stage kept the correspondences the refine stage reports to have converged for."""
    return bool(before.diagnostics.get("refine_converged", False)
                and np.array_equal(before.correspondences, after.correspondences)
                and np.array_equal(before.weights, after.weights))


def _coefficients(states: Sequence[FitState]) -> np.ndarray:
    return np.concatenate([states[0].identity, *(s.expression for s in states)])


def _diagnostics(states: Sequence[FitState], it: int, change: float, seconds: float) -> dict:
    views = []
    for s in states:
        cache = fit_cache(s.model)
        idx = s.active
        P = cache.points(cache.row_of[s.correspondences[idx]], s.identity, s.expression)
        d = s.camera.project(P) - s.landmarks[idx]
        r2 = (d * d).sum(1)
        views.append({
            "rms_residual_px": float(np.sqrt(r2.mean())),
            "mean_residual_px": float(np.sqrt(r2).mean()),
            "n_correspondences": int(idx.size),
            "correspondences": np.where(s.weights > 0, s.correspondences, -1).tolist(),
            **{k: v for k, v in s.diagnostics.items() if isinstance(v, (int, float, str))},
        })
    d: dict[str, Any] = {"iteration": it, "change": change, "seconds": seconds}
    if len(views) == 1:
        d.update(views[0])
    else:
        d["views"] = views
    return d


def _projected(s: FitState) -> np.ndarray:
    out = np.full((68, 2), np.nan)
    idx = np.flatnonzero(s.correspondences >= 0)
    cache = fit_cache(s.model)
    P = cache.points(cache.row_of[s.correspondences[idx]], s.identity, s.expression)
    out[idx] = s.camera.project(P)
    return out


def _residuals(s: FitState) -> np.ndarray:
    return np.linalg.norm(_projected(s) - s.landmarks, axis=1)


# ---- building stages ------------------------------------------------------------------------
def make_stage(kind: str, spec: StageSpec, **overrides: Any) -> Plugin | None:
    """A stage plugin from a name, ``(name, params)``, an instance, or None (refine only).

    ``overrides`` set parameters the plugin has (for example ``noise``) and are ignored otherwise.
    """
    if spec is None or (kind == "refine" and spec == "none"):
        if kind != "refine":
            raise PluginError(f"fit: a {kind} stage is required (use a plugin name)")
        return None
    if isinstance(spec, Plugin):
        if spec.kind != kind:
            raise PluginError(f"fit: {kind}= got a {spec.kind} plugin ({spec.name!r})")
        stage = spec
    elif isinstance(spec, str):
        stage = registry.create(kind, spec)
    elif isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[0], str):
        stage = registry.create(kind, spec[0], **dict(spec[1]))
    else:
        raise PluginError(f"fit: {kind}= must be a plugin name, (name, params) or a plugin, got {spec!r}")
    usable = {k: v for k, v in overrides.items() if v is not None and k in stage.param_names()}
    return stage.set_params(**usable) if usable else stage


def make_fitter(
    model: MorphableModel,
    *,
    camera: StageSpec = "scaled-orthographic",
    contour: StageSpec = "model-contour",
    expression: StageSpec = None,
    identity: StageSpec = "linear-prior",
    refine: StageSpec = "gauss-newton",
    max_iterations: int = 10,
    tolerance: float = 1e-2,
    noise: float | None = None,
    noise_px: float | None = None,
    loss: str = "squared",
    loss_scale: float | None = None,
) -> Fitter:
    """The ``Fitter`` for these stage choices; ``expression=None`` follows the model's kind.

    Stages hold only their parameters, so fitters built from names are reused between calls.
    """
    if not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise PluginError(f"fit: max_iterations must be an integer >= 1, got {max_iterations!r}")
    if not (isinstance(tolerance, (int, float)) and tolerance > 0):
        raise PluginError(f"fit: tolerance must be a positive number, got {tolerance!r}")
    if loss not in ("squared", "huber", "tukey"):
        raise PluginError(f"fit: loss must be 'squared', 'huber' or 'tukey', not {loss!r}")
    if loss_scale is not None and not (isinstance(loss_scale, (int, float)) and loss_scale > 0):
        raise PluginError(f"fit: loss_scale must be a positive number, got {loss_scale!r}")
    if expression is None:
        expression = model.expression_kind
    key = (camera, contour, expression, identity, refine, max_iterations, tolerance, noise, noise_px,
           loss, loss_scale)
    try:
        hash(key)
    except TypeError:  # parameters given as dicts: build afresh
        key = None
    if key is not None and key in _FITTERS and all(s is None or isinstance(s, str) for s in key[:5]):
        return _FITTERS[key]
    fitter = _build_fitter(camera, contour, expression, identity, refine, max_iterations, tolerance,
                           noise, noise_px, loss, loss_scale)
    if key is not None and all(s is None or isinstance(s, str) for s in key[:5]):
        if len(_FITTERS) > 64:
            _FITTERS.clear()
        _FITTERS[key] = fitter
    return fitter


_FITTERS: dict[tuple, Fitter] = {}


def _build_fitter(camera: StageSpec, contour: StageSpec, expression: StageSpec, identity: StageSpec,
                  refine: StageSpec, max_iterations: int, tolerance: float, noise: float | None,
                  noise_px: float | None, loss: str = "squared", loss_scale: float | None = None) -> Fitter:
    ov = {"noise": noise, "noise_px": noise_px}
    return Fitter(
        camera=make_stage("camera", camera, **ov),
        contour=make_stage("contour", contour, **ov),
        expression=make_stage("expression", expression, **ov),
        identity=make_stage("identity", identity, **ov),
        refine=make_stage("refine", refine, **ov),
        max_iterations=int(max_iterations),
        tolerance=float(tolerance),
        loss=loss,
        loss_scale=loss_scale,
    )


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
        from igl_face.models import load_model

        return load_model("sfm")
    if isinstance(model, str):
        from igl_face.models import load_model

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
    from igl_face.landmarks import as_landmarks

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
    camera: StageSpec = "scaled-orthographic",
    contour: StageSpec = "model-contour",
    expression: StageSpec = None,
    identity: StageSpec = "linear-prior",
    refine: StageSpec = "gauss-newton",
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
    with _single_thread():
        (state,), history, converged, times = fitter.run([state])
    times["total"] = time.perf_counter() - t0
    return _result(state, len(history), converged, history, fitter.stages, times)


def fit_multi(
    landmarks_list: Sequence[Any],
    image_sizes: Sequence[tuple[int, int] | None] | None = None,
    *,
    model: MorphableModel | str | None = None,
    camera: StageSpec = "scaled-orthographic",
    contour: StageSpec = "model-contour",
    expression: StageSpec = None,
    identity: StageSpec = "linear-prior",
    refine: StageSpec = "gauss-newton",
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
    with _single_thread():
        states, history, converged, times = fitter.run(states)
    times["total"] = time.perf_counter() - t0
    views = tuple(_result(s, len(history), converged, history, fitter.stages, times) for s in states)
    return MultiFitResult(states[0].identity, views, len(history), converged, tuple(history), times)
