"""Pictures of a fit: the photo with the projected mesh, the input landmarks and their fits.

Drawn with OpenCV (anti-aliased, sub-pixel): the wireframe of the mesh triangles that face the
camera, each input landmark (green), the projection of its model point (red) and a line between
the two (the residual). Landmarks found by a detector (``detected=True``) are drawn as crosses in
orange instead of green dots, so that a picture says where its landmarks came from;
``draw_detections`` draws a detector's faces (box, 68 points, the detector's own points).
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
    detected: bool = False,
    detected_color: Color = (255, 160, 0),
) -> np.ndarray:
    """An ``(h,w,3) uint8`` RGB copy of ``image`` with ``result`` (a ``FitResult``) drawn on it.

    ``detected``: the landmarks came from a detector; they are drawn as ``detected_color`` crosses.
    """
    out = _rgb8(image)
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
        if not np.isfinite(p).all():
            continue
        if detected:
            _cross(out, p, r + 1, detected_color, thick)
        else:
            cv2.circle(out, tuple(_fixed(p)), r * _ONE, landmark_color, -1, cv2.LINE_AA, SHIFT)
    for q in result.projected:
        if np.isfinite(q).all():
            cv2.circle(out, tuple(_fixed(q)), r * _ONE, fitted_color, thick, cv2.LINE_AA, SHIFT)
    return out


def _rgb8(image: np.ndarray) -> np.ndarray:
    img = as_rgb(np.asarray(image))
    if img.dtype != np.uint8:
        img = (img // 257 if img.dtype == np.uint16 else np.clip(img, 0, 255)).astype(np.uint8)
    return np.ascontiguousarray(img.copy())


def _cross(out: np.ndarray, p: np.ndarray, r: float, color: Color, thick: int) -> None:
    """A diagonal cross of half-size ``r`` pixels centred at ``p`` (pixel coordinates)."""
    for d in ((r, r), (r, -r)):
        a, b = np.asarray(p) - d, np.asarray(p) + d
        cv2.line(out, tuple(_fixed(a)), tuple(_fixed(b)), color, thick, cv2.LINE_AA, SHIFT)


def draw_detections(
    image: np.ndarray,
    detections: list,
    *,
    box_color: Color = (80, 160, 255),
    point_color: Color = (255, 160, 0),
    native_color: Color = (200, 200, 200),
) -> np.ndarray:
    """An ``(h,w,3) uint8`` RGB copy of ``image`` with each ``Detection``'s box, its detector's own
    points (small dots) and its 68 ibug points (crosses, as detected landmarks are drawn by
    ``draw_fit``), numbered largest first."""
    out = _rgb8(image)
    h, w = out.shape[:2]
    thick = max(1, round(max(w, h) / 800))
    for k, d in enumerate(detections):
        x0, y0, x1, y1 = d.box
        cv2.rectangle(out, tuple(_fixed((x0, y0))), tuple(_fixed((x1, y1))), box_color, thick,
                      cv2.LINE_AA, SHIFT)
        cv2.putText(out, str(k), (int(x0), max(int(y0) - 4, 10)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4 * thick + 0.2, box_color, thick, cv2.LINE_AA)
        if d.scheme != "ibug68":
            for p in d.landmarks:
                cv2.circle(out, tuple(_fixed(p)), _ONE, native_color, -1, cv2.LINE_AA, SHIFT)
        r = max(2.0, 0.012 * (x1 - x0))
        for p in d.ibug68():
            _cross(out, p, r, point_color, thick)
    return out
