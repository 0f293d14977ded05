"""Blendshape expression weights: bounded least squares with a small ridge.

Blendshape weights have no Gaussian prior, only bounds (``[0, inf)`` by default, from the model's
``expression_bounds``); a ridge of ``regularisation`` (in the units of the identity prior) keeps
nearly dependent blendshapes from cancelling. Solved exactly by a primal active set.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from igl_face.fitting.batch_algebra import (
    NotVectorisable,
    Slots,
    batch_bounded_least_squares,
    batch_coefficient_system,
    batch_noise_pixels,
)
from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.solvers import bounded_least_squares, coefficient_system
from igl_face.fitting.stages import ExpressionStage
from igl_face.fitting.state import DEFAULT_NOISE, NOISE_SCHEMA, FitState, noise_pixels
from igl_face.plugin import Param


class Blendshapes(ExpressionStage):
    """Blendshape weights by bounded least squares (camera and identity fixed)."""

    name = "blendshapes"
    schema: ClassVar[dict[str, Param]] = {
        "regularisation": Param(float, "penalty on the blendshape weights (one unit = one prior standard "
                                "deviation)", low=0.0),
        **NOISE_SCHEMA,
    }
    capabilities = frozenset({"bounded"})

    def __init__(
        self, *, regularisation: float = 1.0, noise: float = DEFAULT_NOISE, noise_px: float | None = None
    ) -> None:
        self.regularisation = regularisation
        self.noise = noise
        self.noise_px = noise_px

    def run(self, state: FitState) -> FitState:
        model = state.model
        q = model.n_expression
        if q == 0:
            return state
        H, g = coefficient_system(state, "expression", noise_pixels(state, self.noise, self.noise_px))
        H = H + self.regularisation * np.eye(q)
        lo, hi = model.expression_bounds[:, 0], model.expression_bounds[:, 1]
        e = bounded_least_squares(H, g, lo, hi, state.expression)
        return state.replace(expression=e)

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once (stacked normal equations, a batched active set)."""
        model = batch.model
        q = model.n_expression
        if q == 0:
            return batch
        try:
            sl = Slots(batch)
        except NotVectorisable:
            return super().run_batch(batch)
        H, g = batch_coefficient_system(batch, sl, "expression",
                                        batch_noise_pixels(batch, self.noise, self.noise_px))
        H = H + self.regularisation * np.eye(q)
        lo, hi = model.expression_bounds[:, 0], model.expression_bounds[:, 1]
        return batch.replace(expression=batch_bounded_least_squares(H, g, lo, hi, batch.expression))
