"""Pictures of a fit: the photo with the projected mesh, the input landmarks and their fits.

Drawn with OpenCV (anti-aliased, sub-pixel): the wireframe of the mesh triangles that face the
camera, each input landmark (green), the projection of its model point (red) and a line between
the two (the residual).
"""

from __future__ import annotations

import cv2
import numpy as np

from igl_face.image import as_rgb

SHIFT = 4
_ONE = 1 << SHIFT


def _fixed(xy: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(xy, np.float64) * _ONE).astype(np.int32)


def front_edges(V: np.ndarray, F: np.ndarray, view: np.ndarray) -> np.ndarray:
    """``(e,2) int64``: unique edges of the triangles whose normal points along ``view (3,)``."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    Ff = F[n @ view > 0]
    E = np.sort(np.concatenate([Ff[:, [0, 1]], Ff[:, [1, 2]], Ff[:, [2, 0]]]), axis=1)
    return np.unique(E, axis=0)


Color = tuple[int, int, int]


def draw_fit(
    image: np.ndarray,
    result,  # noqa: ANN001
    *,
    mesh_color: Color = (80, 160, 255),
    landmark_color: Color = (0, 220, 0),
    fitted_color: Color = (255, 40, 40),
) -> np.ndarray:
    """An ``(h,w,3) uint8`` RGB copy of ``image`` with ``result`` (a ``FitResult``) drawn on it."""
    img = as_rgb(np.asarray(image))
    if img.dtype != np.uint8:
        img = (img // 257 if img.dtype == np.uint16 else np.clip(img, 0, 255)).astype(np.uint8)
    out = np.ascontiguousarray(img.copy())
    h, w = out.shape[:2]
    thick = max(1, round(max(w, h) / 800))
    V = result.vertices
    xy = result.camera.project(V)
    E = front_edges(V, result.model.faces, result.camera.depth_axis)
    layer = out.copy()
    cv2.polylines(layer, list(_fixed(xy[E])), False, mesh_color, 1, cv2.LINE_AA, SHIFT)
    out = cv2.addWeighted(layer, 0.6, out, 0.4, 0.0)
    r = max(2, 2 * thick)
    for p, q in zip(result.landmarks, result.projected, strict=True):
        if np.isfinite(p).all() and np.isfinite(q).all():
            cv2.line(out, tuple(_fixed(p)), tuple(_fixed(q)), (255, 255, 0), thick, cv2.LINE_AA, SHIFT)
    for p in result.landmarks:
        if np.isfinite(p).all():
            cv2.circle(out, tuple(_fixed(p)), r * _ONE, landmark_color, -1, cv2.LINE_AA, SHIFT)
    for q in result.projected:
        if np.isfinite(q).all():
            cv2.circle(out, tuple(_fixed(q)), r * _ONE, fitted_color, thick, cv2.LINE_AA, SHIFT)
    return out
