"""Fitting a morphable face model to 2D landmarks, and the pieces the fitter stages share.

- ``api``: ``fit`` (one photo) and ``fit_multi`` (several photos of one person)
- ``batch_fit``: ``fit_batch`` (many independent faces, vectorised); ``batch_result``:
  ``BatchFitResult``; ``batch_state``: ``BatchState`` (the stages' batched form);
  ``batch_algebra``, ``batch_refine``: the vectorised primitives and Gauss-Newton
- ``result``: ``FitResult``, ``MultiFitResult``; ``driver``: ``Fitter`` (orders the stages, stops)
- ``model``: ``MorphableModel``, ``ModelInstance``, ``ModelLoader``; ``model_io``: load, cache, fetch
- ``camera``: the fitted camera and its estimation primitives; ``landmarks``: ibug-68, readers
- ``photo_landmarks``: a photo's landmarks, given or detected, and the fit options they call for
- ``state``: ``FitState``, ``FitCache``; ``stages``: the stage base classes (one per kind)
- ``outline``: the model vertices that can lie on the projected outline
- ``solvers``: the bounded least-squares (active set) and small SPD solves
- ``stage_compare``: every combination of fitter stages on the same photos (``fit-compare``)
- ``texture``: the photo's colours in the model's UV layout (``extract_texture``, ``merge_textures``)
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "fit": "igl_face.fitting.api",
    "fit_multi": "igl_face.fitting.api",
    "fit_batch": "igl_face.fitting.batch_fit",
    "BatchFitResult": "igl_face.fitting.batch_result",
    "BatchState": "igl_face.fitting.batch_state",
    "FitResult": "igl_face.fitting.result",
    "MultiFitResult": "igl_face.fitting.result",
    "Fitter": "igl_face.fitting.driver",
    "make_fitter": "igl_face.fitting.driver",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'igl_face.fitting' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
