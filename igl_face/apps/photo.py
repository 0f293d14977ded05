"""What the photo applications share: fitting a photo, checking its landmarks, colour layouts, previews."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from igl_face.errors import FitError, ImageError
from igl_face.fitting.model import MorphableModel


# ---- photo helpers shared with the editing app ---------------------------------------------------
def check_landmarks(landmarks: object, size: tuple[int, int], what: str = "landmarks") -> np.ndarray:
    """``(68,2) float64`` ibug landmarks (NaN: missing), checked against an image of ``size = (w, h)``.

    Raises ``LandmarkError`` if they are not 68 points or most of them fall outside the image
    (``igl_face.fitting.landmarks.check_landmarks_in_image``): the landmarks of another image.
    """
    from igl_face.fitting.landmarks import as_landmarks, check_landmarks_in_image

    pts = as_landmarks(landmarks, name=what)
    check_landmarks_in_image(pts, size, name=what)
    return pts


def fit_photo(img: np.ndarray, landmarks: np.ndarray, model: MorphableModel | None = None,
              what: str = "landmarks", **fit_params: Any) -> Any:
    """Fit ``model`` (default: ``load_model("sfm")``) to ``landmarks (68,2)`` of photo ``img``."""
    from igl_face.image import image_size

    size = image_size(img)
    L = check_landmarks(landmarks, size, what)
    if model is None:
        from igl_face.fitting.model_io import load_model

        model = load_model("sfm")
    from igl_face.fitting.api import fit

    return fit(L, image_size=size, model=model, **fit_params)


def fit_model(fit: Any) -> MorphableModel:
    """The model a fit result belongs to."""
    inst = getattr(getattr(fit, "mesh", None), "instance", None)
    model = getattr(inst, "model", None) or getattr(fit, "model", None)
    if model is None:
        raise FitError("the fit result carries no model instance")
    return model


def colour_layout(img: np.ndarray, what: str = "image") -> tuple[np.ndarray, np.ndarray | None]:
    """Split an image into its colour planes (``(h,w)`` grey or ``(h,w,3)`` RGB) and alpha (or None)."""
    a = np.asarray(img)
    if a.dtype not in (np.uint8, np.uint16):
        raise ImageError(f"{what}: expected 8- or 16-bit pixels, got {a.dtype}")
    if a.ndim == 2:
        return a, None
    if a.ndim == 3 and a.shape[2] in (3, 4):
        return a[:, :, :3], (a[:, :, 3] if a.shape[2] == 4 else None)
    if a.ndim == 3 and a.shape[2] in (1, 2):
        return a[:, :, 0], (a[:, :, 1] if a.shape[2] == 2 else None)
    raise ImageError(f"{what}: unsupported image shape {a.shape}")


def recombine(colour: np.ndarray, alpha: np.ndarray | None, like: np.ndarray) -> np.ndarray:
    """Put colour planes and alpha back into the layout of ``like``."""
    if like.ndim == 2 or like.shape[2] == 3:
        return colour
    if like.shape[2] == 1:
        return colour[:, :, None]
    return np.dstack([colour, alpha])


def crop_box(mask: np.ndarray, context: float = 0.6, pad: int = 10) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: a square-ish box around the ``True`` pixels of ``mask (h,w)`` with
    ``context`` times their extent on each side (plus ``pad`` pixels), within the image."""
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return 0, 0, w, h
    cx, cy = (xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2
    half = max(xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()) * (0.5 + context) + pad
    return (int(max(0, np.floor(cx - half))), int(max(0, np.floor(cy - half))),
            int(min(w, np.ceil(cx + half))), int(min(h, np.ceil(cy + half))))


def _label_strip(text: str, width: int, scale: float) -> np.ndarray:
    """A white strip with ``text`` drawn once, in dark grey, fitted to ``width``."""
    font, th = cv2.FONT_HERSHEY_SIMPLEX, 1
    fs = 0.5 * scale
    while fs > 0.3 and cv2.getTextSize(text, font, fs, th)[0][0] > width - 12:
        fs *= 0.92
    hgt = round(26 * scale)
    strip = np.full((hgt, width, 3), 255, np.uint8)
    tht = cv2.getTextSize(text, font, fs, th)[0][1]
    cv2.putText(strip, text, (6, (hgt + tht) // 2), font, fs, (30, 30, 30), th, cv2.LINE_AA)
    return strip


def preview(*images: np.ndarray, labels: tuple[str, ...] = (), height: int = 512,
            box: tuple[int, int, int, int] | None = None,
            arrows: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
            dots: dict[int, np.ndarray] | None = None,
            outlines: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """Images side by side as one RGB uint8 picture, each tile ``height`` pixels high under its label.

    Parameters
    ----------
    images : photos of one size (grey, RGB or RGBA, 8 or 16 bits)
    labels : one per image, each drawn once on a white strip above its tile
    box : ``(x0, y0, x1, y1)``, the same crop of every image (so the tiles show the same pixels)
    arrows : ``{tile: (starts (k,2), ends (k,2))}`` photo pixels, drawn as arrows from start to end
        (blue, Okabe-Ito) after the crop is scaled, so they stay thin and sharp
    dots : ``{tile: (k,2)}`` photo pixels, drawn as orange discs
    outlines : ``{tile: (h,w) bool}``, the outline of a mask drawn as a thin orange line
    """
    from igl_face.image.overlay import OKABE_ITO, PointStyle, draw_marker

    if not images:
        raise ImageError("preview: no images")
    shape = np.asarray(images[0]).shape[:2]
    if any(np.asarray(im).shape[:2] != shape for im in images) and box is not None:
        raise ImageError("preview: a shared crop needs images of one size")
    x0, y0, x1, y1 = box if box is not None else (0, 0, shape[1], shape[0])
    scale = height / 512
    tiles = []
    for i, im in enumerate(images):
        col, _ = colour_layout(im)
        a = col[y0:y1, x0:x1].astype(np.float32)
        if col.dtype == np.uint16:
            a = a / 257.0
        if a.ndim == 2:
            a = np.repeat(a[:, :, None], 3, axis=2)
        s = height / a.shape[0]
        interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
        t = cv2.resize(a, (max(1, round(a.shape[1] * s)), height), interpolation=interp)
        t = np.ascontiguousarray(np.clip(np.rint(t), 0, 255).astype(np.uint8))

        def to_tile(p: np.ndarray, s: float = s) -> np.ndarray:
            return (np.asarray(p, np.float64).reshape(-1, 2) - [x0, y0]) * s - 0.5

        if outlines and i in outlines:
            m = np.ascontiguousarray(outlines[i][y0:y1, x0:x1]).astype(np.uint8)
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            polys = [np.round(to_tile(c.reshape(-1, 2) + 0.5 + [x0, y0]) * 16).astype(np.int32) for c in cs]
            cv2.polylines(t, polys, True, OKABE_ITO["orange"], max(1, round(scale)), cv2.LINE_AA, 4)
        if arrows and i in arrows:
            for p, q in zip(to_tile(arrows[i][0]), to_tile(arrows[i][1]), strict=True):
                L = float(np.hypot(*(q - p)))
                tip = min(0.35, 12 * scale / max(L, 1e-9))
                for wdt, c in ((max(1, round(2 * scale)) + 2, (255, 255, 255)),
                               (max(1, round(2 * scale)), OKABE_ITO["blue"])):
                    cv2.arrowedLine(t, tuple(int(v) for v in np.round(p * 16)), tuple(int(v) for v in
                                    np.round(q * 16)), c, wdt, cv2.LINE_AA, 4, tipLength=tip)
        if dots and i in dots:
            draw_marker(t, to_tile(dots[i]), PointStyle(OKABE_ITO["orange"], "disc", 3.0, "reached"), scale)
        if i < len(labels) and labels[i]:
            t = np.vstack([_label_strip(labels[i], t.shape[1], scale), t])
        tiles.append(t)
    top = max(t.shape[0] for t in tiles)
    tiles = [np.vstack([np.full((top - t.shape[0], t.shape[1], 3), 255, np.uint8), t]) for t in tiles]
    gap = np.full((top, 8, 3), 255, np.uint8)
    row = [tiles[0]]
    for t in tiles[1:]:
        row += [gap, t]
    return np.hstack(row)
