"""Option types for the command line: numbers checked when the arguments are parsed.

``type=number(lo=0)`` accepts a finite float ``>= 0``; ``type=count(lo=1, hi=MAX_ITERATIONS)`` an
integer in range. A bad value is a usage error (one line, exit status 2) before any file is read.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from igl_face.checks import MAX_COUNT, check_count, check_number
from igl_face.errors import IglFaceError


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite float within the bounds."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        try:
            return check_number(value, "the value", lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)
        except IglFaceError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("the value must be", "must be")) from None

    parse.__name__ = "number"
    return parse


def count(lo: int = 0, hi: int = MAX_COUNT) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        try:
            return check_count(value, "the value", lo=lo, hi=hi)
        except IglFaceError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("the value must be", "must be")) from None

    parse.__name__ = "integer"
    return parse
