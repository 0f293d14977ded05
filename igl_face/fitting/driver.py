"""The fitter: an ordered list of stage plugins and a stopping rule (``Fitter``, ``make_fitter``).

Each iteration runs, per view, the camera, contour and expression stages, then the identity stage
over all views, then the optional refine stage; it stops when the relative coefficient change falls
below ``tolerance`` or after ``max_iterations``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from igl_face.errors import PluginError
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.state import FitState, fit_cache
from igl_face.plugin import Plugin
from igl_face.registry import registry

StageSpec = str | Plugin | tuple[str, Mapping[str, Any]] | None

DEFAULT_STAGES: dict[str, str | None] = {
    "camera": "scaled-orthographic",
    "contour": "model-contour",
    "expression": None,
    "identity": "linear-prior",
    "refine": "gauss-newton",
}
"""The default plugin of each stage kind (``expression``: ``expression_stage(model)``), defined once
here for ``fit``, ``fit_multi`` and the command line."""

EXPRESSION_STAGES = {"blendshapes": "blendshapes", "pca": "pca"}
"""The expression stage that fits each kind of expression basis a model can have."""

def expression_stage(model: MorphableModel) -> str:
    """The default expression stage for ``model``'s kind of expression basis."""
    return EXPRESSION_STAGES[model.expression_kind]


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
            from igl_face.fitting.state import noise_pixels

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
    """``(68,)`` pixel distance of each landmark from its model point (NaN where it has none)."""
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
    camera: StageSpec = DEFAULT_STAGES["camera"],
    contour: StageSpec = DEFAULT_STAGES["contour"],
    expression: StageSpec = None,
    identity: StageSpec = DEFAULT_STAGES["identity"],
    refine: StageSpec = DEFAULT_STAGES["refine"],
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
        expression = expression_stage(model)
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
