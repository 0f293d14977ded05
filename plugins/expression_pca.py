"""PCA expression coefficients: least squares with the N(0, I) prior (a linear MAP solve)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from igl_face.fitting.batch_algebra import (
    NotVectorisable,
    Slots,
    batch_coefficient_system,
    batch_noise_pixels,
    batch_solve,
)
from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.solvers import coefficient_system
from igl_face.fitting.stages import ExpressionStage
from igl_face.fitting.state import DEFAULT_NOISE, NOISE_SCHEMA, FitState, noise_pixels
from igl_face.plugin import Param


class PCAExpression(ExpressionStage):
    """PCA expression by least squares with its Gaussian prior (camera and identity fixed)."""

    name = "pca"
    schema: ClassVar[dict[str, Param]] = dict(NOISE_SCHEMA)
    capabilities = frozenset({"prior"})

    def __init__(self, *, noise: float = DEFAULT_NOISE, noise_px: float | None = None) -> None:
        self.noise = noise
        self.noise_px = noise_px

    def run(self, state: FitState) -> FitState:
        q = state.model.n_expression
        if q == 0:
            return state
        H, g = coefficient_system(state, "expression", noise_pixels(state, self.noise, self.noise_px))
        return state.replace(expression=np.linalg.solve(H + np.eye(q), g))

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once (stacked normal equations, batched solves)."""
        q = batch.model.n_expression
        if q == 0:
            return batch
        try:
            sl = Slots(batch)
        except NotVectorisable:
            return super().run_batch(batch)
        H, g = batch_coefficient_system(batch, sl, "expression",
                                        batch_noise_pixels(batch, self.noise, self.noise_px))
        return batch.replace(expression=batch_solve(H + np.eye(q), g))
