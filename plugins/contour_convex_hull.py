"""Contour correspondences from the convex hull of the projected model (the seed's method).

The face outline in a photo is the silhouette of the head; for a face model seen by a
weak-perspective camera its extreme points are vertices of the convex hull of the projection.
Each outline landmark takes the hull vertex nearest to it. Only vertices of the model's 3D hulls
are projected (``igl_face.stages.outline_candidates``): the hull of a projection is the projection
of the hull.
"""

from __future__ import annotations

import cv2
import numpy as np

from igl_face.stages import ContourStage, FitState, contour_landmarks, fit_cache


class ConvexHull(ContourStage):
    """Each outline landmark takes its nearest vertex on the convex hull of the projected model."""

    name = "convex-hull"
    capabilities = frozenset({"both_sides"})

    def __init__(self, *, weight: float = 1.0) -> None:
        self.weight = weight

    def run(self, state: FitState) -> FitState:
        cache = fit_cache(state.model)
        c = contour_landmarks()
        corr = state.correspondences.copy()
        w = state.weights.copy()
        corr[c], w[c] = -1, 0.0
        have = c[np.isfinite(state.landmarks[c, 0])]
        if have.size and state.camera is not None:
            rows = cache.outline
            xy = state.camera.project(cache.points(rows, state.identity, state.expression))
            hull = cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()
            H = xy[hull]
            d = ((state.landmarks[have, None, :] - H[None]) ** 2).sum(-1)
            corr[have] = cache.vertices[rows[hull[d.argmin(1)]]]
            w[have] = self.weight
        return state.replace(correspondences=corr, weights=w, diagnostics={"contour": self.name})
