"""Argument checks shared by the Python API and the command line: one clear error per mistake.

``check_number(value, "margin", lo=0)`` returns ``value`` as a float when it is a finite real number
within the bounds, and raises the given ``IglFaceError`` subclass naming the argument otherwise
(NaN, an infinity, a string, a bool, a value out of range). ``check_count`` does the same for
integer counts, which always have an upper bound: an iteration count of 10**9 is a mistake, not a
long run. The command line's option types (``igl_face.cli.options``) call these, so that a bad
option is refused before any file is read.
"""

from __future__ import annotations

import math
import numbers

from igl_face.errors import IglFaceError

MAX_ITERATIONS = 10_000
"""The upper bound of every iteration count igl-face accepts (fitting, deformers' outer loops)."""

MAX_COUNT = 1_000_000_000
"""The upper bound of face, vertex and pixel counts given as arguments."""


def _bounds(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return "finite"


def check_number(
    value: object,
    name: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    error: type[IglFaceError] = IglFaceError,
) -> float:
    """``value`` as a float if it is a finite real number within ``[lo, hi]`` (open ends with
    ``lo_open``/``hi_open``); else ``error`` naming ``name`` and what is allowed."""
    want = "a finite number" if lo is None and hi is None else f"a number {_bounds(lo, hi, lo_open, hi_open)}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{name} must be {want}, got {value!r} ({type(value).__name__})")
    x = float(value)
    if not math.isfinite(x):
        raise error(f"{name} must be {want}, got {x}")
    if (lo is not None and (x < lo or (lo_open and x == lo))) or (
            hi is not None and (x > hi or (hi_open and x == hi))):
        raise error(f"{name} must be {want}, got {x:g}")
    return x


def check_count(
    value: object,
    name: str,
    *,
    lo: int = 0,
    hi: int = MAX_COUNT,
    error: type[IglFaceError] = IglFaceError,
) -> int:
    """``value`` as an int if it is an integer in ``[lo, hi]``; else ``error`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise error(f"{name} must be an integer in [{lo}, {hi}], got {value!r} ({type(value).__name__})")
    if not lo <= int(value) <= hi:
        raise error(f"{name} must be an integer in [{lo}, {hi}], got {int(value)}")
    return int(value)


__all__ = ["MAX_COUNT", "MAX_ITERATIONS", "check_count", "check_number"]
