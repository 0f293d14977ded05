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


def _convert_like(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``src`` colour planes in ``dst``'s channel count and depth, as float32."""
    s = src.astype(np.float32)
    if src.dtype != dst.dtype:
        s = s * (257.0 if dst.dtype == np.uint16 else 1.0 / 257.0)
    if dst.ndim == 2 and s.ndim == 3:
        s = cv2.cvtColor(s, cv2.COLOR_RGB2GRAY)
    elif dst.ndim == 3 and s.ndim == 2:
        s = np.repeat(s[:, :, None], 3, axis=2)
    return s


def preview(*images: np.ndarray, labels: tuple[str, ...] = (), height: int = 512) -> np.ndarray:
    """Images side by side as one RGB uint8 picture of the given height, each with an optional label."""
    tiles = []
    for i, im in enumerate(images):
        col, _ = colour_layout(im)
        a = col.astype(np.float32)
        if col.dtype == np.uint16:
            a = a / 257.0
        if a.ndim == 2:
            a = np.repeat(a[:, :, None], 3, axis=2)
        s = height / a.shape[0]
        t = cv2.resize(a, (max(1, round(a.shape[1] * s)), height), interpolation=cv2.INTER_AREA)
        t = np.ascontiguousarray(np.clip(t, 0, 255).astype(np.uint8))
        if i < len(labels) and labels[i]:
            scale = height / 700
            org = (8, max(12, round(28 * scale)))
            cv2.putText(t, labels[i], org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
            cv2.putText(t, labels[i], org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(t)
    gap = np.full((height, 8, 3), 255, np.uint8)
    row = [tiles[0]]
    for t in tiles[1:]:
        row += [gap, t]
    return np.hstack(row)
