"""Photo input and output through OpenCV, in RGB(A) order, written atomically.

``read_image`` returns ``(h,w)`` (grey), ``(h,w,3)`` (RGB) or ``(h,w,4)`` (RGBA) arrays of the
file's own depth (uint8 or uint16); ``write_image`` writes the same layouts back, so an output
keeps its input's size and colour mode.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from igl_face.errors import ImageError
from igl_face.files import atomic_path


def read_image(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a photo (PNG, JPEG, PPM/PGM, BMP, TIFF, WebP, ...) as an RGB(A) or grey array."""
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"{os.fspath(path)}: no such image file")
    data = np.fromfile(p, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise ImageError(f"{os.fspath(path)}: not a readable image (unknown format or corrupted)")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    return np.ascontiguousarray(img)


def image_size(img: np.ndarray) -> tuple[int, int]:
    """``(width, height)`` of an image array."""
    return int(img.shape[1]), int(img.shape[0])


def as_rgb(img: np.ndarray) -> np.ndarray:
    """An ``(h,w,3)`` RGB view of a grey, RGB or RGBA image (same dtype)."""
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    return img[:, :, :3]


def write_image(path: str | os.PathLike[str], img: np.ndarray) -> None:
    """Write a grey, RGB or RGBA array atomically; the format follows the extension."""
    a = np.asarray(img)
    if a.dtype not in (np.uint8, np.uint16) or a.ndim not in (2, 3):
        raise ImageError(f"{os.fspath(path)}: cannot write an image of dtype {a.dtype}, shape {a.shape}")
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    elif a.ndim == 3 and a.shape[2] == 4:
        a = cv2.cvtColor(a, cv2.COLOR_RGBA2BGRA)
    ext = Path(path).suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, a)
    if not ok:
        raise ImageError(f"{os.fspath(path)}: cannot encode an image as {ext!r}")
    with atomic_path(path) as tmp:
        buf.tofile(tmp)
