"""The camera facts a photo's EXIF block records, read with Pillow (a dependency of matplotlib).

Only what the fitter uses: the 35 mm equivalent focal length (EXIF tag ``FocalLengthIn35mmFilm``,
0xA405, in the Exif sub-IFD), from which a perspective camera takes its focal length in pixels.
"""

from __future__ import annotations

import os

FOCAL_LENGTH_35MM_TAG = 0xA405
EXIF_IFD = 0x8769


def focal_length_35mm(path: str | os.PathLike[str]) -> float | None:
    """The photo's 35 mm equivalent focal length in mm, or None when its EXIF does not say (no EXIF,
    a format without it, an unreadable file, or Pillow missing)."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        return None
    try:
        with Image.open(path) as im:
            exif = im.getexif()
            value = exif.get_ifd(EXIF_IFD).get(FOCAL_LENGTH_35MM_TAG, exif.get(FOCAL_LENGTH_35MM_TAG))
    except (OSError, ValueError, SyntaxError, KeyError, TypeError):
        return None
    try:
        f = float(value) if value is not None else None
    except (TypeError, ValueError):
        return None
    return f if f is not None and f > 0 else None


__all__ = ["focal_length_35mm"]
