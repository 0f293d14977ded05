"""The results of a fit: ``FitResult`` (one photo) and ``MultiFitResult`` (several photos, one identity)."""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.camera import Camera
from igl_face.fitting.model import ModelInstance, MorphableModel
from igl_face.plugin import Plugin

FIT_FORMAT = "igl-face-fit"
"""The ``format`` of ``fit.json`` (``fit``) and of ``fit-multi``'s ``fit.json``."""
FIT_VERSION = 1
"""Its ``version``; a reader refuses another."""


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
    def rms_residual_px(self) -> float:
        """Root mean square of the finite residuals, in pixels (``fit.json``'s ``rms_residual_px``)."""
        r = self.residuals[np.isfinite(self.residuals)]
        return float(np.sqrt(np.mean(r * r))) if r.size else float("nan")

    @property
    def rms_residual(self) -> float:
        """Deprecated name of ``rms_residual_px``, kept for one release."""
        import warnings

        warnings.warn("FitResult.rms_residual is deprecated; use rms_residual_px", DeprecationWarning,
                      stacklevel=2)
        return self.rms_residual_px

    def __repr__(self) -> str:
        state = "converged" if self.converged else "not converged"
        stages = ", ".join(f"{k}={s.name}" for k, s in self.stages.items() if s is not None)
        return (f"FitResult(model={self.model.name!r}, {self.iterations} iterations, {state}, "
                f"rms_residual_px={self.rms_residual_px:.3g}, stages: {stages or 'none'})")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description (camera, coefficients, residuals, history, timings)."""
        yaw, pitch, roll = self.camera.euler_angles

        def nan_list(a: np.ndarray) -> list:
            return [None if not np.isfinite(x) else float(x) for x in np.ravel(a)]

        return {
            "format": FIT_FORMAT,
            "version": FIT_VERSION,
            "model": self.model.name,
            "model_licence": self.model.licence,
            "image_size": list(self.image_size) if self.image_size else None,
            "camera": {**self.camera.to_dict(), "yaw": yaw, "pitch": pitch, "roll": roll},
            "identity": self.identity.tolist(),
            "expression": dict(zip(self.model.expression_names, self.expression.tolist(), strict=False)),
            "landmarks": [nan_list(p) for p in self.landmarks],
            "correspondences": self.correspondences.tolist(),
            "projected": [nan_list(p) for p in self.projected],
            "residuals": nan_list(self.residuals),
            "rms_residual_px": self.rms_residual_px,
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
        """The morphable model of every view."""
        return self.views[0].model

    def __repr__(self) -> str:
        state = "converged" if self.converged else "not converged"
        rms = ", ".join(f"{v.rms_residual_px:.3g}" for v in self.views)
        return (f"MultiFitResult(model={self.model.name!r}, {len(self.views)} views, {self.iterations} "
                f"iterations, {state}, rms_residual_px=[{rms}])")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description: the shared identity and each view's fit."""
        views = []
        for v in self.views:
            d = v.to_dict()
            for k in ("identity", "history", "format", "version", "model_licence"):
                d.pop(k)
            views.append(d)
        return {
            "format": FIT_FORMAT,
            "version": FIT_VERSION,
            "model": self.model.name,
            "model_licence": self.model.licence,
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


def load_fit_instance(path: str | os.PathLike[str], model: MorphableModel | None = None) -> ModelInstance:
    """The fitted face of a ``fit.json`` as a ``ModelInstance`` (for Face IK on a fit's output).

    ``fit``'s file gives its identity and expression; ``fit-multi``'s gives the shared identity
    with a neutral expression (its ``mesh.obj``). ``model`` defaults to the file's ``model`` name.
    Raises ``ModelError`` naming the file for another format or version, or coefficients that do
    not fit the model.
    """

    from igl_face.files import read_document
    from igl_face.fitting.model_io import load_model

    p = os.fspath(path)
    doc = read_document(p, FIT_FORMAT, (FIT_VERSION,), "an igl-face fit file", ModelError)
    if model is None:
        name = doc.get("model")
        if not isinstance(name, str):
            raise ModelError(f"{p}: no model name")
        model = load_model(name)
    expr = doc.get("expression", {}) if "views" not in doc else {}
    try:
        a = np.asarray(doc["identity"], np.float64)
        e = np.array([float(expr.get(n, 0.0)) for n in model.expression_names]) if isinstance(expr, dict) \
            else np.asarray(expr, np.float64)
        return model.instance(a, e)
    except (KeyError, TypeError, ValueError, ModelError) as exc:
        raise ModelError(f"{p}: coefficients do not fit model {model.name!r}: {exc}") from None
