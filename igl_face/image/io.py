"""Photo input and output through OpenCV, in RGB(A) order, written atomically.

``read_image`` returns ``(h,w)`` (grey), ``(h,w,3)`` (RGB) or ``(h,w,4)`` (RGBA) arrays of the
file's own depth (uint8 or uint16; a floating-point TIFF with values in [0, 1] becomes uint16,
other depths are refused); ``write_image`` writes the same layouts back, so an output keeps its
input's size and colour mode. A 16-bit image written to a format that holds 8 bits per channel
(JPEG, BMP, WebP) is scaled to 8 bits (``round(v / 257)``), never clipped to white.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from igl_face.errors import ImageError
from igl_face.files import (
    ENV_MAX_PIXELS,
    IMAGE_EXTENSIONS,
    atomic_path,
    check_input_file,
    display_path,
    max_image_pixels,
)

EIGHT_BIT_FORMATS = (".jpg", ".jpeg", ".bmp", ".webp")
"""Output formats OpenCV writes with 8 bits per channel only."""


def read_image(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a photo (PNG, JPEG, PPM/PGM, BMP, TIFF, WebP, ...) as an RGB(A) or grey array."""
    if path is None or not isinstance(path, (str, os.PathLike)):
        raise ImageError(f"read_image: expected a file path, got {type(path).__name__}")
    check_input_file(path, ImageError)
    p = Path(path)
    label = display_path(path)
    _check_pixels(p, label)
    try:
        data = np.fromfile(p, dtype=np.uint8)
    except OSError as exc:
        raise ImageError(f"{label}: cannot read: {exc.strerror or exc}") from None
    with _native_stderr() as messages:
        try:
            img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        except cv2.error:
            img = None
    if img is None:
        why = f": {messages[0]}" if messages else ""
        raise ImageError(f"{label}: not a readable image (unknown format or corrupted{why})")
    _check_pixels(p, label, (img.shape[1], img.shape[0]))
    if messages:  # libjpeg decodes a damaged file and says so: tell the user once, in one line
        warnings.warn(f"{label}: damaged image, decoded anyway ({messages[0]})", stacklevel=2)
    img = _to_integer_depth(img, label)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    return np.ascontiguousarray(img)


_OPENCV_LOG_PREFIX = re.compile(r"^\[\s*[A-Z]+:[^\]]*\]\s+global\s+\S+\s+\S+\s+")


@contextlib.contextmanager
def _native_stderr() -> Iterator[list[str]]:
    """Collect what native decoders (libpng, libjpeg, OpenCV's log) print on file descriptor 2
    while the block runs, so that a damaged photo gives one message of ours, not their lines."""
    messages: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no descriptor 2 (an embedding host): leave it
        yield messages
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield messages
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", errors="replace")
            messages.extend(_OPENCV_LOG_PREFIX.sub("", line).strip() for line in text.splitlines()
                            if line.strip())


def _check_pixels(path: Path, label: str, size: tuple[int, int] | None = None) -> None:
    """Refuse an image of more than ``max_image_pixels()`` pixels: by the size its header declares
    (PNG, JPEG, Netpbm, BMP: before decoding it), else by ``size``, its decoded size."""
    if size is None:
        from igl_face.batch.headers import image_size_from_header

        try:
            size = image_size_from_header(path)
        except ImageError:  # a format the header reader does not know, or a broken header: decoding tells
            return
    limit = max_image_pixels()
    if size[0] * size[1] > limit:
        raise ImageError(f"{label}: {size[0]}x{size[1]} pixels is more than the limit of {limit} pixels "
                         f"(set {ENV_MAX_PIXELS} to allow more)")


def _to_integer_depth(img: np.ndarray, label: str) -> np.ndarray:
    """uint8 and uint16 as they are; floating point in [0, 1] to uint16; other depths refused."""
    if img.dtype in (np.uint8, np.uint16):
        return img
    if img.dtype.kind == "f":
        a = img.astype(np.float64)
        if not np.isfinite(a).all():
            raise ImageError(f"{label}: a floating-point image with NaN or infinite pixels")
        lo, hi = float(a.min()), float(a.max())
        if lo < 0 or hi > 1:
            raise ImageError(f"{label}: a floating-point image with values in [{lo:g}, {hi:g}]; "
                             "only [0, 1] is understood (convert it to 8 or 16 bits)")
        return np.round(a * 65535.0).astype(np.uint16)
    raise ImageError(f"{label}: {img.dtype} pixels are not supported (use 8 or 16 bits per channel)")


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
    if path is None or not isinstance(path, (str, os.PathLike)):
        raise ImageError(f"write_image: expected a file path, got {type(path).__name__}")
    label = display_path(path)
    a = np.asarray(img)
    layout_ok = a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))
    if a.dtype not in (np.uint8, np.uint16) or not layout_ok:
        raise ImageError(f"{label}: cannot write an image of dtype {a.dtype}, shape {a.shape}")
    ext = Path(path).suffix.lower()
    if ext not in IMAGE_EXTENSIONS:
        raise ImageError(f"{label}: unknown image extension {ext or '(none)'!r}; "
                         f"use {', '.join(IMAGE_EXTENSIONS)}")
    if a.dtype == np.uint16 and ext in EIGHT_BIT_FORMATS:
        a = np.round(a / 257.0).astype(np.uint8)
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    elif a.ndim == 3 and a.shape[2] == 4:
        a = cv2.cvtColor(a, cv2.COLOR_RGBA2BGRA)
    try:
        ok, buf = cv2.imencode(ext, a)
    except cv2.error as exc:
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else "OpenCV refused"
        raise ImageError(f"{label}: OpenCV cannot write this image as {ext!r}: {reason}") from None
    if not ok:
        raise ImageError(f"{label}: OpenCV cannot write this image as {ext!r}")
    with atomic_path(path) as tmp:
        buf.tofile(tmp)
