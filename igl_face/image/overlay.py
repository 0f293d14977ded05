"""Pictures of a fit: the photo cropped to the face, the projected mesh, the landmarks and their fits.

Drawn with OpenCV (anti-aliased, sub-pixel) on the crop resampled to a readable size: a light,
thin wireframe of the mesh triangles that face the camera, a thin line from each given landmark to
its fitted point (the residual), the points themselves, and a small legend with the rms residual
in a corner. Each kind of point has one ``PointStyle`` (colour, marker, size, legend label) in
``POINT_STYLES``; the given landmarks are blue discs and the fitted points orange crosses (the
Okabe-Ito colours, told apart with every common colour-vision deficiency, and by shape alone).

Another kind of point is drawn by passing it to ``draw_fit(points={kind: xy})`` with a style of
its own, registered in ``POINT_STYLES`` or given through ``styles``; it joins the legend and the
crop. Landmarks found by a detector rather than given (``draw_fit(detected=True)``) are drawn in the
``detected`` style, sky-blue diamonds, in place of the given landmarks' discs; ``draw_detections``
draws a detector's faces (box, its own points, the 68 ibug points in that style).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from igl_face.image.io import as_rgb

SHIFT = 4
_ONE = 1 << SHIFT

Color = tuple[int, int, int]
MARKERS = ("disc", "cross", "plus", "square", "diamond", "triangle", "ring")


@dataclass(frozen=True)
class PointStyle:
    """How one kind of point is drawn: RGB ``color``, ``marker`` (one of ``MARKERS``), ``size``
    (radius in output pixels), ``label`` in the legend."""

    color: Color
    marker: str
    size: float
    label: str


OKABE_ITO = {"blue": (0, 114, 178), "orange": (230, 159, 0), "sky": (86, 180, 233),
             "green": (0, 158, 115), "vermillion": (213, 94, 0), "purple": (204, 121, 167),
             "yellow": (240, 228, 66)}
"""The Okabe-Ito palette (RGB), distinguishable under the common colour-vision deficiencies."""

POINT_STYLES: dict[str, PointStyle] = {
    "given": PointStyle(OKABE_ITO["blue"], "disc", 3.5, "given landmarks"),
    "fitted": PointStyle(OKABE_ITO["orange"], "cross", 4.5, "fitted model points"),
    "detected": PointStyle(OKABE_ITO["sky"], "diamond", 4.5, "detected landmarks"),
}
"""The style of each kind of point; a new kind adds an entry (or passes ``styles`` to ``draw_fit``)."""

MESH_COLOR: Color = (235, 235, 235)
MESH_OPACITY = 0.25
RESIDUAL_COLOR: Color = (255, 255, 255)


def _fixed(xy: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(xy, np.float64) * _ONE).astype(np.int32)


def front_edges(V: np.ndarray, F: np.ndarray, view: np.ndarray) -> np.ndarray:
    """``(e,2) int64``: unique edges of the triangles whose normal points along ``view (3,)``."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    Ff = F[n @ view > 0]
    E = np.sort(np.concatenate([Ff[:, [0, 1]], Ff[:, [1, 2]], Ff[:, [2, 0]]]), axis=1)
    return np.unique(E, axis=0)


def face_box(points: np.ndarray, size: tuple[int, int], margin: float = 0.25) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` pixels: the box around the finite ``points (k,2)`` grown by ``margin``
    times its larger side on every side, within the image of ``size = (w, h)`` (the whole image
    when no point is finite). Every finite point inside the image lies strictly inside the box."""
    w, h = size
    P = np.asarray(points, np.float64).reshape(-1, 2)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) == 0:
        return 0, 0, w, h
    lo, hi = P.min(axis=0), P.max(axis=0)
    pad = margin * float(max(hi - lo)) + 2.0
    x0, y0 = int(np.floor(lo[0] - pad)), int(np.floor(lo[1] - pad))
    x1, y1 = int(np.ceil(hi[0] + pad)), int(np.ceil(hi[1] + pad))
    return max(0, x0), max(0, y0), min(w, x1), min(h, y1)


def fit_box(result, size: tuple[int, int], margin: float = 0.08,  # noqa: ANN001
            extra: list[np.ndarray] | None = None) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the overlay's crop of a photo of ``size = (w, h)`` for ``result`` (a
    ``FitResult``): ``face_box`` of the given landmarks, their fitted points, the projected
    camera-facing mesh vertices and any ``extra`` points ``(k,2)``."""
    V = result.vertices
    E = front_edges(V, result.model.faces, result.camera.depth_axis)
    mesh_xy = result.camera.project(V)[np.unique(E)]
    pts = [np.asarray(result.landmarks, np.float64), np.asarray(result.projected, np.float64), mesh_xy,
           *(np.asarray(p, np.float64).reshape(-1, 2) for p in (extra or []))]
    return face_box(np.vstack(pts), size, margin)


def draw_marker(img: np.ndarray, xy: np.ndarray, style: PointStyle, scale: float = 1.0) -> None:
    """Draw ``style``'s marker at each finite point of ``xy (k,2)`` (OpenCV pixel coordinates) in place."""
    r = style.size * scale
    t = max(1, round(1.2 * scale))
    dark = (20, 20, 20)
    for p in np.asarray(xy, np.float64).reshape(-1, 2):
        if not np.isfinite(p).all():
            continue
        c = tuple(int(v) for v in _fixed(p))
        q = r * _ONE
        if style.marker in ("disc", "ring"):
            if style.marker == "disc":
                cv2.circle(img, c, round(q + _ONE * 0.8), dark, -1, cv2.LINE_AA, SHIFT)
                cv2.circle(img, c, round(q), style.color, -1, cv2.LINE_AA, SHIFT)
            else:
                cv2.circle(img, c, round(q), style.color, t, cv2.LINE_AA, SHIFT)
            continue
        if style.marker in ("cross", "plus"):
            d = q * (0.75 if style.marker == "cross" else 1.0)
            segs = ([(-d, -d, d, d), (-d, d, d, -d)] if style.marker == "cross"
                    else [(-d, 0, d, 0), (0, -d, 0, d)])
            for width, col in ((t + 2, dark), (t, style.color)):
                for a, b, e, f in segs:
                    cv2.line(img, (round(c[0] + a), round(c[1] + b)), (round(c[0] + e), round(c[1] + f)),
                             col, width, cv2.LINE_AA, SHIFT)
            continue
        if style.marker == "square":
            d = 0.8 * q
            pts = [(-d, -d), (d, -d), (d, d), (-d, d)]
        elif style.marker == "diamond":
            pts = [(0, -q), (q, 0), (0, q), (-q, 0)]
        elif style.marker == "triangle":
            pts = [(0, -q), (0.87 * q, 0.5 * q), (-0.87 * q, 0.5 * q)]
        else:
            raise ValueError(f"unknown marker {style.marker!r}; expected one of {', '.join(MARKERS)}")
        poly = np.array([[round(c[0] + a), round(c[1] + b)] for a, b in pts], np.int32)
        cv2.polylines(img, [poly], True, dark, t + 2, cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [poly], True, style.color, t, cv2.LINE_AA, SHIFT)


def draw_legend(img: np.ndarray, entries: list[tuple[PointStyle | None, str]], corner: str = "top-left",
                scale: float = 1.0) -> None:
    """A small legend in a corner of ``img`` (in place): one line per ``(style or None, text)`` on a
    translucent dark box, each text drawn once."""
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, max(1, round(scale))
    line = round(20 * scale)
    pad = round(8 * scale)
    widths = [cv2.getTextSize(text, font, fs, th)[0][0] + (round(22 * scale) if st else 0)
              for st, text in entries]
    bw, bh = max(widths) + 2 * pad, line * len(entries) + pad
    H, W = img.shape[:2]
    x0 = pad if "left" in corner else W - bw - pad
    y0 = pad if "top" in corner else H - bh - pad
    x0, y0 = max(0, x0), max(0, y0)
    box = img[y0:y0 + bh, x0:x0 + bw]
    box[...] = (0.35 * box + 0.65 * np.array([25, 25, 25])).astype(np.uint8)
    for i, (st, text) in enumerate(entries):
        yc = y0 + pad // 2 + line * i + line // 2
        tx = x0 + pad
        if st is not None:
            draw_marker(img, np.array([[tx + 6 * scale, yc]]), PointStyle(st.color, st.marker,
                                                                          min(st.size, 5.0), st.label), scale)
            tx += round(22 * scale)
        cv2.putText(img, text, (tx, yc + round(5 * scale)), font, fs, (245, 245, 245), th, cv2.LINE_AA)


def _to_uint8_rgb(image: np.ndarray) -> np.ndarray:
    img = as_rgb(np.asarray(image))
    if img.dtype != np.uint8:
        img = (img // 257 if img.dtype == np.uint16 else np.clip(img, 0, 255)).astype(np.uint8)
    return np.ascontiguousarray(img)


def draw_fit(
    image: np.ndarray,
    result,  # noqa: ANN001
    *,
    full: bool = False,
    margin: float = 0.08,
    long_side: tuple[int, int] = (640, 1024),
    points: Mapping[str, np.ndarray] | None = None,
    styles: Mapping[str, PointStyle] | None = None,
    detected: bool = False,
) -> np.ndarray:
    """An RGB uint8 picture of ``result`` (a ``FitResult``) over ``image``.

    Parameters
    ----------
    image : (h,w), (h,w,3) or (h,w,4) uint8/uint16 photo
    full : the whole photo; by default the crop around the projected face mesh, the landmarks and
        their fits (``face_box`` with ``margin``), which holds every given and fitted point
    long_side : (smallest, largest) length in pixels of the picture's longer side: a small crop is
        enlarged (bilinear) so the markers are readable, a large one reduced (area averaging)
    points : further kinds of points, ``{kind: (k,2) float64 pixels}``, drawn with their style
    styles : styles over ``POINT_STYLES`` (a kind not in either is an error)
    detected : the fit's landmarks came from a detector: drawn (and labelled) in the ``detected``
        style instead of the ``given`` one

    Returns ``(H,W,3) uint8``; the crop's box in the photo is ``face_box`` of every point drawn and
    of the mesh's camera-facing vertices.
    """
    st = {**POINT_STYLES, **(styles or {})}
    extra = {k: np.asarray(v, np.float64).reshape(-1, 2) for k, v in (points or {}).items()}
    for k in extra:
        if k not in st:
            raise KeyError(f"no style for points of kind {k!r}; pass styles={{{k!r}: PointStyle(...)}}")
    img = _to_uint8_rgb(image)
    h, w = img.shape[:2]
    given, fitted = np.asarray(result.landmarks, np.float64), np.asarray(result.projected, np.float64)
    V = result.vertices
    E = front_edges(V, result.model.faces, result.camera.depth_axis)
    mesh_xy = result.camera.project(V)
    x0, y0, x1, y1 = (0, 0, w, h) if full else fit_box(result, (w, h), margin, list(extra.values()))
    crop = img[y0:y1, x0:x1]
    n = max(crop.shape[:2])
    s = float(np.clip(n, *long_side)) / n
    out_size = (max(1, round(crop.shape[1] * s)), max(1, round(crop.shape[0] * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    out = np.ascontiguousarray(cv2.resize(crop, out_size, interpolation=interp) if s != 1 else crop.copy())
    scale = max(out.shape[:2]) / 800.0
    scale = float(np.clip(scale, 0.8, 1.6))

    def to_out(p: np.ndarray) -> np.ndarray:  # photo pixel coordinates -> OpenCV coordinates in `out`
        return (np.asarray(p, np.float64) - [x0, y0]) * s - 0.5

    xy = to_out(mesh_xy)
    layer = out.copy()
    cv2.polylines(layer, list(_fixed(xy[E])), False, MESH_COLOR, 1, cv2.LINE_AA, SHIFT)
    out = cv2.addWeighted(layer, MESH_OPACITY, out, 1.0 - MESH_OPACITY, 0.0)
    g, f = to_out(given), to_out(fitted)
    ok = np.isfinite(g).all(axis=1) & np.isfinite(f).all(axis=1)
    for p, q in zip(g[ok], f[ok], strict=True):
        cv2.line(out, tuple(int(v) for v in _fixed(p)), tuple(int(v) for v in _fixed(q)), RESIDUAL_COLOR,
                 1, cv2.LINE_AA, SHIFT)
    inputs = st["detected" if detected else "given"]
    draw_marker(out, g, inputs, scale)
    draw_marker(out, f, st["fitted"], scale)
    for k, P in extra.items():
        draw_marker(out, to_out(P), st[k], scale)
    entries: list[tuple[PointStyle | None, str]] = [(inputs, inputs.label),
                                                    (st["fitted"], st["fitted"].label)]
    entries += [(st[k], st[k].label) for k in extra]
    entries.append((None, f"rms residual {result.rms_residual_px:.2f} px"))
    draw_legend(out, entries, "top-left", scale)
    return out


def draw_detections(image: np.ndarray, detections: list, *, box_color: Color = OKABE_ITO["orange"],
                    native_color: Color = (200, 200, 200),
                    long_side: tuple[int, int] = (640, 2048)) -> np.ndarray:
    """An RGB uint8 picture of the whole ``image`` with each ``Detection``'s box and number (largest
    first, from 0), its detector's own points (small grey dots) and its 68 ibug points in the
    ``detected`` style; resized (bilinear up, area averaging down) so that its longer side lies in
    ``long_side``, as ``draw_fit`` does, so that the markers are readable."""
    img = _to_uint8_rgb(image)
    h, w = img.shape[:2]
    s = float(np.clip(max(h, w), *long_side)) / max(h, w)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    out = np.ascontiguousarray(cv2.resize(img, size, interpolation=interp) if s != 1 else img.copy())
    scale = float(np.clip(max(out.shape[:2]) / 800.0, 0.8, 1.6))
    t = max(1, round(scale))

    def to_out(p: np.ndarray) -> np.ndarray:  # photo pixel coordinates -> OpenCV coordinates in `out`
        return np.asarray(p, np.float64) * s - 0.5

    st = POINT_STYLES["detected"]
    for k, d in enumerate(detections):
        (x0, y0), (x1, y1) = to_out(np.asarray(d.box, np.float64).reshape(2, 2))
        cv2.rectangle(out, tuple(int(v) for v in _fixed((x0, y0))), tuple(int(v) for v in _fixed((x1, y1))),
                      box_color, t, cv2.LINE_AA, SHIFT)
        cv2.putText(out, str(k), (int(x0), max(int(y0) - 4, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale,
                    box_color, t, cv2.LINE_AA)
        if d.scheme != "ibug68":
            for p in to_out(d.landmarks):
                cv2.circle(out, tuple(int(v) for v in _fixed(p)), _ONE, native_color, -1, cv2.LINE_AA, SHIFT)
        size_px = float(np.clip(0.012 * (x1 - x0) / scale, 2.0, st.size))
        draw_marker(out, to_out(d.ibug68()), PointStyle(st.color, st.marker, size_px, st.label), scale)
    draw_legend(out, [(st, st.label)], "top-left", scale)
    return out
