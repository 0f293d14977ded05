"""Which model vertices can lie on the projected outline of the face, and the fixed correspondences.

The outline (contour) landmarks, ibug 1-8 and 10-17, have no fixed vertex: for each of a grid of
viewing directions the outline candidates are computed once per model (``outline_candidates_by_view``),
and a fit picks the direction nearest its camera (``outline_rows``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from igl_face.fitting.camera import Camera
from igl_face.fitting.landmarks import CONTOUR_LEFT, CONTOUR_RIGHT
from igl_face.fitting.model import MorphableModel

if TYPE_CHECKING:
    from igl_face.fitting.state import FitCache

OUTLINE_YAWS = tuple(range(-70, 71, 10))
OUTLINE_PITCHES = tuple(range(-40, 41, 10))


def outline_candidates_by_view(
    model: MorphableModel, n_components: int = 5, spread: float = 2.5
) -> dict[tuple[int, int], np.ndarray]:
    """Vertices that can lie on the convex hull of the projected model, per viewing direction.

    For each ``(yaw, pitch)`` on a 10-degree grid (``OUTLINE_YAWS`` x ``OUTLINE_PITCHES``), the
    union of the hull vertices of the orthographic projections of the mean, of the mean moved
    ``spread`` standard deviations along each of the first identity components and of each
    expression, seen from that direction and its grid neighbours (roll does not change which
    vertices are extreme). Returns ``{(yaw, pitch): (h,) int64}`` sorted vertex ids.
    """
    import cv2

    from igl_face.fitting.camera import rotation_from_euler

    n = model.n_vertices
    shapes = [model.mean]
    for j in range(min(n_components, model.n_identity)):
        d = model.identity_basis[:, j].reshape(n, 3)
        shapes += [model.mean + spread * d, model.mean - spread * d]
    for j in range(model.n_expression):
        shapes.append(model.mean + model.expression_basis[:, j].reshape(n, 3))
    hulls: dict[tuple[int, int], set[int]] = {}
    for y in OUTLINE_YAWS:
        for p in OUTLINE_PITCHES:
            Rt = rotation_from_euler(y, p, 0.0)[:2].T
            ids: set[int] = set()
            for S in shapes:
                ids.update(cv2.convexHull((S @ Rt).astype(np.float32), returnPoints=False).ravel().tolist())
            hulls[y, p] = ids
    out = {}
    for y, p in hulls:
        ids = set()
        for dy in (-10, 0, 10):
            for dp in (-10, 0, 10):
                ids |= hulls.get((y + dy, p + dp), set())
        out[y, p] = np.array(sorted(ids), dtype=np.int64)
    return out




# ---- helpers shared by the stages -----------------------------------------------------------
def outline_rows(cache: FitCache, camera: Camera) -> np.ndarray:
    """Compact rows of the outline candidates for this camera's viewing direction (all of them
    outside the precomputed range)."""
    yaw, pitch, _ = camera.euler_angles
    key = (round(yaw / 10.0) * 10, round(pitch / 10.0) * 10)
    return cache.outline_by_view.get(key, cache.outline)


def contour_landmarks() -> np.ndarray:
    """``(16,) int64``: the 0-based ibug indices of the face-outline landmarks (1-8, 10-17)."""
    return np.concatenate([CONTOUR_RIGHT, CONTOUR_LEFT])


def fixed_correspondences(model: MorphableModel) -> np.ndarray:
    """``(68,) int64``: the model's fixed landmark vertices, -1 for the contour and unmapped ones."""
    return np.array(model.landmark_vertices, dtype=np.int64)
