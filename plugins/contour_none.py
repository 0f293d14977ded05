"""No contour handling: the face-outline landmarks are left out of the fit."""

from __future__ import annotations

import numpy as np

from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.outline import contour_landmarks
from igl_face.fitting.stages import ContourStage
from igl_face.fitting.state import FitState


class NoContour(ContourStage):
    """Leave the face-outline landmarks (ibug 1-8, 10-17) out of the fit."""

    name = "none"

    def __init__(self) -> None:
        pass

    def run(self, state: FitState) -> FitState:
        c = contour_landmarks()
        corr = state.correspondences.copy()
        w = state.weights.copy()
        corr[c] = -1
        w[c] = 0.0
        return state.replace(correspondences=corr, weights=w, diagnostics={"contour": "none"})

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once."""
        c = contour_landmarks()
        corr = batch.correspondences.copy()
        w = batch.weights.copy()
        corr[:, c] = -1
        w[:, c] = 0.0
        return batch.replace(correspondences=corr, weights=w,
                             diagnostics={"contour": np.full(len(batch), "none", object)})
