"""Plain JSON values from what igl-face computes: numpy arrays and scalars become lists and numbers,
non-finite floats become ``null`` (JSON has no NaN), anything else its ``repr``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def jsonable(v: Any) -> Any:
    """``v`` as nested lists, dicts, numbers, strings, booleans and ``None``."""
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (np.integer, np.floating, np.bool_)):
        return jsonable(v.item())
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    return repr(v)
