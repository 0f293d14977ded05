"""Contour correspondences from the convex hull of the projected model (the seed's method).

The face outline in a photo is the silhouette of the head; for a face model seen by a
weak-perspective camera its extreme points are vertices of the convex hull of the projection.
Each outline landmark takes the hull vertex nearest to it. Only vertices of the model's 3D hulls
that can be extreme in the current viewing direction are projected
(``igl_face.fitting.outline.outline_candidates_by_view``).
"""

from __future__ import annotations

from typing import ClassVar

import cv2
import numpy as np

from igl_face.fitting.outline import contour_landmarks, outline_rows
from igl_face.fitting.stages import ContourStage
from igl_face.fitting.state import FitState, fit_cache
from igl_face.plugin import Param


class ConvexHull(ContourStage):
    """Each outline landmark takes its nearest vertex on the convex hull of the projected model.

    ``hysteresis`` (a fraction of the eye-corner distance) keeps the previous iteration's vertex
    while it is at most that much farther than the nearest one, so that the iteration settles.
    """

    name = "convex-hull"
    schema: ClassVar[dict[str, Param]] = {
        "weight": Param(float, "weight of the outline landmarks relative to the fixed ones", low=0.0),
        "hysteresis": Param(float, "keep last iteration's vertex while at most this much farther "
                            "(fraction of the eye-corner distance)", low=0.0, high=1.0),
    }
    capabilities = frozenset({"both_sides"})

    def __init__(self, *, weight: float = 1.0, hysteresis: float = 0.05) -> None:
        self.weight = weight
        self.hysteresis = hysteresis

    def run(self, state: FitState) -> FitState:
        cache = fit_cache(state.model)
        c = contour_landmarks()
        corr = state.correspondences.copy()
        w = state.weights.copy()
        corr[c], w[c] = -1, 0.0
        have = c[np.isfinite(state.landmarks[c, 0])]
        if have.size and state.camera is not None:
            rows = outline_rows(cache, state.camera)
            xy = state.camera.project(cache.points(rows, state.identity, state.expression))
            hull = cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()
            H = xy[hull]
            d = np.sqrt(((state.landmarks[have, None, :] - H[None]) ** 2).sum(-1))
            best = d.argmin(1)
            if self.hysteresis > 0:
                # keep last iteration's vertex while it is still on the hull and nearly as near:
                # neighbouring hull vertices otherwise trade places from one iteration to the next
                slack = self.hysteresis * cache.eye_distance * state.camera.depth_scale
                prev = cache.row_of[np.maximum(state.correspondences[have], 0)]
                pos = np.flatnonzero(prev[:, None] == rows[hull][None, :].repeat(len(have), 0))
                for i, j in zip(*np.unravel_index(pos, (len(have), hull.size)), strict=True):
                    if state.correspondences[have[i]] >= 0 and d[i, j] <= d[i, best[i]] + slack:
                        best[i] = j
            corr[have] = cache.vertices[rows[hull[best]]]
            w[have] = self.weight
        return state.replace(correspondences=corr, weights=w, diagnostics={"contour": self.name})
