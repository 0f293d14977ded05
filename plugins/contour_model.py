"""Contour correspondences among the model's outline candidates, by the current yaw (as eos).

The model lists candidate vertices for the outline of each face side. The camera's yaw chooses
the side (eos: yaw >= 0, the subject looking to their left, uses the right side); each outline
landmark of that side takes the nearest projected candidate. Huber et al., "A Multiresolution 3D
Morphable Face Model and Fitting Framework", VISAPP 2016.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from igl_face.errors import PluginError
from igl_face.fitting.batch_algebra import batch_points
from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.landmarks import CONTOUR_LEFT, CONTOUR_RIGHT
from igl_face.fitting.outline import contour_landmarks
from igl_face.fitting.stages import ContourStage
from igl_face.fitting.state import FitState, fit_cache
from igl_face.plugin import Param


class ModelContour(ContourStage):
    """Each outline landmark of the side chosen by the yaw takes its nearest projected candidate.

    ``sides="yaw"`` uses one side as eos does; ``"both"`` uses both sides, each with its own
    candidates; ``frontal`` (degrees) uses both sides while ``|yaw| < frontal``.
    """

    name = "model-contour"
    schema: ClassVar[dict[str, Param]] = {
        "sides": Param(str, "outline side(s) used: the one the yaw shows (as eos), or both",
                       choices=("yaw", "both")),
        "frontal": Param(float, "use both sides while |yaw| is below this (degrees)", low=0.0, high=90.0),
        "weight": Param(float, "weight of the outline landmarks relative to the fixed ones", low=0.0),
    }
    capabilities = frozenset({"needs_contour_candidates"})

    def __init__(self, *, sides: str = "yaw", frontal: float = 0.0, weight: float = 1.0) -> None:
        self.sides = sides
        self.frontal = frontal
        self.weight = weight

    def _check(self) -> None:
        if self.sides not in ("yaw", "both"):
            raise PluginError(
                f"contour plugin 'model-contour': sides must be 'yaw' or 'both', not {self.sides!r}"
            )

    def run(self, state: FitState) -> FitState:
        self._check()
        cache = fit_cache(state.model)
        c = contour_landmarks()
        corr = state.correspondences.copy()
        w = state.weights.copy()
        corr[c], w[c] = -1, 0.0
        if state.camera is None:
            return state.replace(correspondences=corr, weights=w)
        yaw = state.camera.euler_angles[0]
        use = []
        if self.sides == "both" or abs(yaw) < self.frontal or yaw >= 0:
            use.append((CONTOUR_RIGHT, cache.contour_right))
        if self.sides == "both" or abs(yaw) < self.frontal or yaw < 0:
            use.append((CONTOUR_LEFT, cache.contour_left))
        for lms, rows in use:
            have = lms[np.isfinite(state.landmarks[lms, 0])]
            if not (have.size and rows.size):
                continue
            xy = state.camera.project(cache.points(rows, state.identity, state.expression))
            d = ((state.landmarks[have, None, :] - xy[None]) ** 2).sum(-1)
            corr[have] = cache.vertices[rows[d.argmin(1)]]
            w[have] = self.weight
        return state.replace(
            correspondences=corr, weights=w, diagnostics={"contour": self.name, "yaw": yaw}
        )

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once: each side's candidates projected for the whole batch,
        the nearest one per landmark by ``argmin`` over a ``(B,8,c)`` distance array."""
        self._check()
        cache = fit_cache(batch.model)
        c = contour_landmarks()
        corr = batch.correspondences.copy()
        w = batch.weights.copy()
        corr[:, c], w[:, c] = -1, 0.0
        if batch.camera is None:
            return batch.replace(correspondences=corr, weights=w)
        if batch.camera.objects is not None:  # a non-affine camera model: face by face
            return super().run_batch(batch)
        yaw = batch.camera.yaw
        both = self.sides == "both"
        front = np.abs(yaw) < self.frontal
        for lms, rows, use in ((CONTOUR_RIGHT, cache.contour_right, both | front | (yaw >= 0)),
                               (CONTOUR_LEFT, cache.contour_left, both | front | (yaw < 0))):
            have = np.isfinite(batch.landmarks[:, lms, 0]) & use[:, None]
            if not (have.any() and rows.size):
                continue
            xy = batch.camera.project(batch_points(cache, rows, batch.identity, batch.expression))
            d = ((batch.landmarks[:, lms, None, :] - xy[:, None]) ** 2).sum(-1)
            best = cache.vertices[rows[np.argmin(np.nan_to_num(d, nan=np.inf), axis=2)]]
            corr[:, lms] = np.where(have, best, corr[:, lms])
            w[:, lms] = np.where(have, self.weight, w[:, lms])
        names = np.full(len(batch), self.name, object)
        return batch.replace(correspondences=corr, weights=w, diagnostics={"contour": names, "yaw": yaw})
