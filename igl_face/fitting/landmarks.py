"""2D facial landmarks in the ibug 68-point scheme: reading files, validating arrays, regions.

Landmarks are ``(68,2) float64`` image coordinates, x to the right, y down, in pixels, in the
convention of ibug ``.pts`` files (used as they are, as eos does). A missing point is a row of NaN
and is simply not used; infinite values are an error.

Readers, chosen by extension:

- ``.pts`` (ibug): ``version: 1``, ``n_points: 68``, ``{``, one ``x y`` line per point, ``}``.
- ``.ljson`` (menpo): ``{"landmarks": {"points": [[y, x], ...]}}`` (version 2) or
  ``{"groups": {name: {"landmarks": {"points": ...}}}}`` (version 3); ``null`` marks a missing
  point. menpo stores image points as 0-based ``(y, x)`` and writes ``.pts`` 1-based, so the
  points are swapped to ``(x, y)`` and shifted by +1: a menpo ``.pts`` and ``.ljson`` of the same
  face read the same.
- ``.json``: ``[[x, y], ...]`` or ``{"points": [[x, y], ...]}``, ``null`` for a missing point.
- ``.csv`` / ``.txt``: one ``x,y`` line per point (commas, semicolons or spaces), an optional
  header line naming the columns (``x`` and ``y`` columns are used when named), empty or ``nan``
  fields for a missing point, ``#`` comments.

Indices below are 0-based (ibug number minus one). "Right" and "left" are the face's own sides:
ibug 1-8 and the right eye (37-42) appear on the image's left in a frontal photo.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.errors import LandmarkError

N_IBUG68 = 68


def _names() -> tuple[str, ...]:
    jaw = [f"jaw-{i}" for i in range(1, 18)]
    jaw[8] = "chin"
    brows = ["right-brow-outer", "right-brow-2", "right-brow-middle", "right-brow-4", "right-brow-inner",
             "left-brow-inner", "left-brow-4", "left-brow-middle", "left-brow-2", "left-brow-outer"]
    nose = ["nose-bridge-top", "nose-bridge-2", "nose-bridge-3", "nose-tip",
            "nostril-right", "nose-base-right", "nose-base-middle", "nose-base-left", "nostril-left"]
    eyes = ["right-eye-outer", "right-eye-top-outer", "right-eye-top-inner", "right-eye-inner",
            "right-eye-bottom-inner", "right-eye-bottom-outer",
            "left-eye-inner", "left-eye-top-inner", "left-eye-top-outer", "left-eye-outer",
            "left-eye-bottom-outer", "left-eye-bottom-inner"]
    outer = ["mouth-right-corner", "upper-lip-right-2", "upper-lip-right-1", "upper-lip-middle",
             "upper-lip-left-1", "upper-lip-left-2", "mouth-left-corner", "lower-lip-left-2",
             "lower-lip-left-1", "lower-lip-middle", "lower-lip-right-1", "lower-lip-right-2"]
    inner = ["inner-mouth-right-corner", "inner-upper-lip-right", "inner-upper-lip-middle",
             "inner-upper-lip-left", "inner-mouth-left-corner", "inner-lower-lip-left",
             "inner-lower-lip-middle", "inner-lower-lip-right"]
    return (*jaw, *brows, *nose, *eyes, *outer, *inner)


IBUG68_NAMES: tuple[str, ...] = _names()
"""Name of each ibug-68 point, in order (``IBUG68_NAMES[36] == "right-eye-outer"``, ibug 37)."""


def _r(first: int, last: int) -> np.ndarray:
    """0-based indices of ibug points ``first`` to ``last`` (1-based, inclusive), read-only."""
    a = np.arange(first - 1, last, dtype=np.int64)
    a.setflags(write=False)
    return a


JAW = _r(1, 17)
CONTOUR_RIGHT = _r(1, 8)
CHIN = 8
CONTOUR_LEFT = _r(10, 17)
RIGHT_BROW = _r(18, 22)
LEFT_BROW = _r(23, 27)
BROWS = _r(18, 27)
NOSE_BRIDGE = _r(28, 31)
NOSE_BASE = _r(32, 36)
NOSE = _r(28, 36)
RIGHT_EYE = _r(37, 42)
LEFT_EYE = _r(43, 48)
EYES = _r(37, 48)
OUTER_MOUTH = _r(49, 60)
INNER_MOUTH = _r(61, 68)
MOUTH = _r(49, 68)
RIGHT_EYE_OUTER = 36  # ibug 37
LEFT_EYE_OUTER = 45  # ibug 46
NOSE_TIP = 30  # ibug 31
MOUTH_RIGHT_CORNER = 48  # ibug 49
MOUTH_LEFT_CORNER = 54  # ibug 55

REGIONS: dict[str, np.ndarray] = {
    "jaw": JAW, "contour-right": CONTOUR_RIGHT, "contour-left": CONTOUR_LEFT,
    "right-brow": RIGHT_BROW, "left-brow": LEFT_BROW, "brows": BROWS,
    "nose-bridge": NOSE_BRIDGE, "nose-base": NOSE_BASE, "nose": NOSE,
    "right-eye": RIGHT_EYE, "left-eye": LEFT_EYE, "eyes": EYES,
    "outer-mouth": OUTER_MOUTH, "inner-mouth": INNER_MOUTH, "mouth": MOUTH,
}
"""0-based index sets of the ibug-68 regions, by name."""

MIRROR = np.array(
    [*range(16, -1, -1), *range(26, 16, -1), 27, 28, 29, 30, 35, 34, 33, 32, 31,
     45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40,
     54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55, 64, 63, 62, 61, 60, 67, 66, 65],
    dtype=np.int64,
)
"""``MIRROR[i]``: the ibug-68 point that ``i`` becomes when the face is mirrored left-right."""
MIRROR.setflags(write=False)


# ---- reading --------------------------------------------------------------------------------------
def load_landmarks(path: str | os.PathLike[str], n: int = N_IBUG68) -> np.ndarray:
    """Read ``n`` 2D landmarks from a ``.pts``, ``.ljson``, ``.json`` or ``.csv``/``.txt`` file.

    Returns ``(n,2) float64`` (x right, y down, pixels), NaN rows for missing points. Raises
    ``LandmarkError`` naming the file (and line) for a malformed file, a wrong number of points,
    non-numeric or infinite values.
    """
    from igl_face.files import display_path, read_input

    if path is None or not isinstance(path, (str, os.PathLike)):
        raise LandmarkError(f"load_landmarks: expected a file path, got {type(path).__name__}")
    p = Path(path)
    name = display_path(path)
    ext = p.suffix.lower()
    readers = {".pts": _read_pts, ".ljson": _read_ljson, ".json": _read_json, ".csv": _read_csv,
               ".txt": _read_csv}
    if ext not in readers:
        raise LandmarkError(f"{name}: unknown landmark file type {ext or '(none)'!r}; "
                            f"expected one of {', '.join(readers)}")
    if not os.path.lexists(path):
        raise LandmarkError(f"{name}: landmark file not found")
    try:
        text = read_input(path, LandmarkError, document=True).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise LandmarkError(f"{name}: not a text file (binary or wrong encoding)") from None
    pts = readers[ext](text, name)
    return _finish(pts, n, name)


def _finish(pts: np.ndarray, n: int, what: str) -> np.ndarray:
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise LandmarkError(f"{what}: landmarks must be (n,2) points, got shape {pts.shape}")
    if pts.shape[0] != n:
        raise LandmarkError(f"{what}: {pts.shape[0]} points, expected {n} (the ibug 68-point scheme)"
                            if n == N_IBUG68 else f"{what}: {pts.shape[0]} points, expected {n}")
    if np.isinf(pts).any():
        bad = sorted({int(i) + 1 for i in np.nonzero(np.isinf(pts))[0]})
        raise LandmarkError(
            f"{what}: infinite coordinates at point(s) {bad[:10]} (use NaN for a missing point)"
        )
    pts = pts.copy()
    pts[np.isnan(pts).any(axis=1)] = np.nan
    return pts


def _number(tok: Any, what: str) -> float:
    if tok is None:
        return math.nan
    if isinstance(tok, bool):
        raise LandmarkError(f"{what}: {tok!r} is not a number")
    if isinstance(tok, (int, float)):
        return float(tok)
    if isinstance(tok, str):
        s = tok.strip()
        if s == "" or s.lower() in ("nan", "null", "none", "na"):
            return math.nan
        try:
            return float(s)
        except ValueError:
            pass
    raise LandmarkError(f"{what}: {tok!r} is not a number")


def _read_pts(text: str, name: str) -> np.ndarray:
    lines = text.splitlines()
    declared: int | None = None
    i = 0
    while i < len(lines) and lines[i].strip() != "{":
        s = lines[i].strip()
        if s.lower().startswith("n_points"):
            value = s.split(":", 1)[1] if ":" in s else ""
            try:
                declared = int(value)
            except ValueError:
                raise LandmarkError(f"{name}:{i + 1}: bad n_points line {s!r}") from None
        elif s and not s.lower().startswith(("version", "image_size", "#")):
            raise LandmarkError(f"{name}:{i + 1}: not an ibug .pts file (expected a header and '{{', "
                                f"got {s[:40]!r})")
        i += 1
    if i == len(lines):
        raise LandmarkError(f"{name}: not an ibug .pts file: no '{{' line opening the points")
    rows = []
    for j in range(i + 1, len(lines)):
        s = lines[j].strip()
        if s == "}":
            break
        if not s or s.startswith("#"):
            continue
        toks = s.split()
        if len(toks) != 2:
            raise LandmarkError(f"{name}:{j + 1}: expected 'x y' (two numbers), got {s[:40]!r}")
        rows.append([_number(t, f"{name}:{j + 1}") for t in toks[:2]])
    else:
        raise LandmarkError(f"{name}: truncated .pts file: no closing '}}'")
    pts = np.array(rows, dtype=np.float64).reshape(-1, 2)
    if declared is not None and declared != len(rows):
        raise LandmarkError(f"{name}: header says n_points {declared}, the file has {len(rows)} points")
    return pts


def _json(text: str, name: str) -> Any:
    try:
        return json.loads(text)
    except RecursionError:
        raise LandmarkError(f"{name}: malformed JSON: nested too deeply") from None
    except ValueError as exc:
        raise LandmarkError(f"{name}: malformed JSON: {exc}") from None


def _point_list(obj: Any, what: str) -> np.ndarray:
    if not isinstance(obj, list):
        raise LandmarkError(f"{what}: points must be a list of [x, y] pairs")
    rows = []
    for k, p in enumerate(obj):
        if p is None:
            rows.append([math.nan, math.nan])
            continue
        if isinstance(p, dict) and "point" in p:
            p = p["point"]
        if not isinstance(p, list) or len(p) != 2:
            raise LandmarkError(f"{what}: point {k + 1} is {p!r}, not a pair of coordinates")
        rows.append([_number(t, f"{what}: point {k + 1}") for t in p])
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


def _read_json(text: str, name: str) -> np.ndarray:
    doc = _json(text, name)
    if isinstance(doc, dict):
        if "points" in doc:
            doc = doc["points"]
        elif "landmarks" in doc:
            raise LandmarkError(f"{name}: looks like a menpo landmark file; name it .ljson "
                                "(menpo stores points as (y, x))")
        else:
            raise LandmarkError(f"{name}: expected [[x, y], ...] or {{\"points\": [[x, y], ...]}}")
    return _point_list(doc, name)


def _ljson_points(group: Any) -> Any:
    lms = group.get("landmarks") if isinstance(group, dict) else None
    return lms.get("points") if isinstance(lms, dict) else None


def _read_ljson(text: str, name: str) -> np.ndarray:
    doc = _json(text, name)
    if not isinstance(doc, dict):
        raise LandmarkError(f"{name}: not a menpo .ljson file (expected a JSON object)")
    groups = doc.get("groups")
    if isinstance(groups, list):  # version 1: [{"label", "landmarks": [{"point": [y, x]}, ...]}, ...]
        yx: list = []
        for g in groups:
            lms = g.get("landmarks") if isinstance(g, dict) else None
            if not isinstance(lms, list):
                raise LandmarkError(f"{name}: malformed .ljson group (expected a list of landmarks)")
            yx.extend(lms)
        return _swap_shift(_point_list(yx, name))
    if isinstance(groups, dict):  # version 3: {"groups": {name: {"landmarks": {"points": ...}}}}
        found = {k: _ljson_points(g) for k, g in groups.items()}
        found = {k: v for k, v in found.items() if isinstance(v, list)}
        pick = [k for k, v in found.items() if len(v) == N_IBUG68] or list(found)
        if len(pick) != 1:
            raise LandmarkError(f"{name}: {len(found)} landmark groups ({', '.join(found)}), none or "
                                "several of 68 points; keep one group")
        return _swap_shift(_point_list(found[pick[0]], name))
    points = _ljson_points(doc)
    if points is None:
        raise LandmarkError(f"{name}: not a menpo .ljson file: no landmarks.points")
    return _swap_shift(_point_list(points, name))


def _swap_shift(yx: np.ndarray) -> np.ndarray:
    return yx[:, ::-1] + 1.0


def _read_csv(text: str, name: str) -> np.ndarray:
    lines = [(k + 1, ln) for k, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        return np.zeros((0, 2))
    sample = lines[0][1]
    delim = "," if "," in sample else ";" if ";" in sample else None
    def split(s: str) -> list[str]:
        return next(csv.reader(io.StringIO(s), delimiter=delim)) if delim else s.split()
    cols = (0, 1)
    first = [t.strip() for t in split(lines[0][1])]
    try:
        [float(t) for t in first if t and t.lower() not in ("nan", "na", "null", "none")]
        header = False
    except ValueError:
        header = True
    if header:
        low = [t.lower() for t in first]
        if "x" in low and "y" in low:
            cols = (low.index("x"), low.index("y"))
        elif len(low) != 2:
            raise LandmarkError(f"{name}:{lines[0][0]}: header {first} names no 'x' and 'y' columns")
        lines = lines[1:]
    rows = []
    for k, ln in lines:
        toks = split(ln)
        if len(toks) != (len(first) if header else 2):  # a row longer than the header: a shifted table
            raise LandmarkError(f"{name}:{k}: expected {'x,y' if not header else f'{len(first)} columns'}, "
                                f"got {ln.strip()[:40]!r}")
        rows.append([_number(toks[c], f"{name}:{k}") for c in cols])
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


# ---- arrays ---------------------------------------------------------------------------------------
def as_landmarks(obj: Any, n: int = N_IBUG68, *, name: str = "landmarks") -> np.ndarray:
    """``(n,2) float64`` landmarks from an array-like (NaN rows: missing) or a landmark file path.

    The result is a new array; the caller's is never modified. Raises ``LandmarkError`` for a wrong
    shape, non-numeric or infinite values.
    """
    if isinstance(obj, (str, os.PathLike)):
        return load_landmarks(obj, n)
    kind = getattr(obj, "dtype", None)
    if kind is not None and np.dtype(kind).kind not in "biuf":  # complex, text, dates: no coordinates
        raise LandmarkError(f"{name}: not an array of real numbers (dtype {np.dtype(kind)}; expected ({n},2) "
                            "x, y coordinates)")
    try:
        a = np.array(obj, dtype=np.float64)
    except (TypeError, ValueError):
        raise LandmarkError(f"{name}: not an array of numbers (expected ({n},2) x, y coordinates)") from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise LandmarkError(f"{name}: landmarks must be ({n},2) x, y coordinates, got shape {a.shape}")
    return _finish(a, n, name)


def save_landmarks(path: str | os.PathLike[str], lm: np.ndarray) -> None:
    """Write landmarks as an ibug ``.pts`` file (atomically); missing points are written ``nan``."""
    from igl_face.files import write_text

    a = as_landmarks(lm, n=np.asarray(lm).shape[0] if np.ndim(lm) == 2 else N_IBUG68)
    body = "\n".join(f"{x:.6f} {y:.6f}" for x, y in a)
    write_text(path, f"version: 1\nn_points: {a.shape[0]}\n{{\n{body}\n}}\n")


FAR_OUTSIDE = 10.0
"""A point farther than this many image sizes (the larger side) from the image centre is refused."""


def check_landmarks_in_image(
    lm: np.ndarray, image_size: tuple[int, int] | np.ndarray, *, name: str = "landmarks"
) -> None:
    """Raise ``LandmarkError`` if most of the given points fall outside the image.

    ``image_size`` is ``(width, height)`` or an image array ``(h,w[,c])``. Points a little outside
    (a face cut by the frame) are fine; landmarks of another image, or in another unit, are not,
    and neither is any point more than ``FAR_OUTSIDE`` image sizes away (a corrupted value).
    """
    a = as_landmarks(lm, n=np.asarray(lm).shape[0] if np.ndim(lm) == 2 else N_IBUG68, name=name)
    if isinstance(image_size, np.ndarray) and image_size.ndim >= 2:
        w, h = image_size.shape[1], image_size.shape[0]
    else:
        w, h = (int(v) for v in image_size)
    ok = ~np.isnan(a).any(axis=1)
    if not ok.any():
        raise LandmarkError(f"{name}: every point is missing (NaN)")
    x, y = a[ok, 0], a[ok, 1]
    inside = (x >= 0) & (x <= w) & (y >= 0) & (y <= h)
    if inside.sum() * 2 < ok.sum():
        raise LandmarkError(
            f"{name}: {ok.sum() - inside.sum()} of {ok.sum()} points fall outside the {w}x{h} image "
            f"(x in [{x.min():.0f}, {x.max():.0f}], y in [{y.min():.0f}, {y.max():.0f}]); "
            "are these the landmarks of this image?"
        )
    reach = FAR_OUTSIDE * max(w, h, 1)
    far = np.flatnonzero(ok & (np.abs(np.nan_to_num(a) - [w / 2, h / 2]) > reach).any(axis=1))
    if far.size:
        i = int(far[0])
        raise LandmarkError(
            f"{name}: point(s) {(far + 1).tolist()[:10]} lie absurdly far outside the {w}x{h} image "
            f"(point {i + 1} at ({a[i, 0]:.6g}, {a[i, 1]:.6g})); use NaN for a missing point"
        )


__all__ = [
    "IBUG68_NAMES",
    "MIRROR",
    "N_IBUG68",
    "REGIONS",
    "as_landmarks",
    "check_landmarks_in_image",
    "load_landmarks",
    "save_landmarks",
]
