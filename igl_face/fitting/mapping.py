"""The landmark definitions of a morphable model in eos's file formats, shared by the model loaders.

- ``ibug_to_*.txt`` (TOML): ``[landmark_mappings]`` maps ibug-68 numbers (1-based) to model vertex
  indices (0-based); the contour landmarks (ibug 1-8, 10-17) have no fixed vertex.
- ``*_model_contours.json``: ``{"model_contour": {"right_contour": [...], "left_contour": [...]}}``,
  the model vertices each side's outline landmarks may land on.

eos ships them for the Surrey Face Model and the Basel Face Models 2009 and 2017 (``share/``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from igl_face.errors import ModelError
from igl_face.files import load_json, load_toml, read_input
from igl_face.fitting.landmarks import N_IBUG68


def _read_bytes(path: str | os.PathLike[str], hint: str) -> bytes:
    if not Path(path).exists():
        raise ModelError(f"{os.fspath(path)}: file not found" + (f"; {hint}" if hint else ""))
    return read_input(path, ModelError, document=True)


def read_landmark_mapping(path: str | os.PathLike[str], n_vertices: int, *,
                          hint: str = "") -> np.ndarray:
    """The ibug-68 to model-vertex mapping of an eos TOML file, ``(68,) int64`` (-1: unmapped)."""
    doc = load_toml(_read_bytes(path, hint), os.fspath(path), ModelError,
                    what="a valid TOML landmark mapping")
    table = doc.get("landmark_mappings")
    if not isinstance(table, dict) or not table:
        raise ModelError(f"{os.fspath(path)}: has no [landmark_mappings] table")
    out = np.full(N_IBUG68, -1, np.int64)
    for key, v in table.items():
        if not (key.isdigit() and 1 <= int(key) <= N_IBUG68):
            raise ModelError(f"{os.fspath(path)}: landmark {key!r} is not an ibug number 1-{N_IBUG68}")
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < n_vertices:
            raise ModelError(
                f"{os.fspath(path)}: landmark {key} maps to vertex {v!r}, outside the model's "
                f"{n_vertices} vertices (mapping for another model?)"
            )
        out[int(key) - 1] = v
    return out


def read_model_contours(path: str | os.PathLike[str], n_vertices: int, *,
                        hint: str = "") -> tuple[np.ndarray, np.ndarray]:
    """The ``(right, left)`` contour candidate vertices, ``(c,) int64`` each, of an eos contour file."""
    doc = load_json(_read_bytes(path, hint), f"{os.fspath(path)}: not an eos model contour file", ModelError)
    try:
        c = doc["model_contour"]
        sides = [np.asarray(c[k]) for k in ("right_contour", "left_contour")]
    except (UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise ModelError(f"{os.fspath(path)}: not an eos model contour file "
                         f"({{\"model_contour\": {{\"right_contour\": [...], \"left_contour\": [...]}}}}): "
                         f"{type(exc).__name__}: {exc}") from None
    for side, a in zip(("right", "left"), sides, strict=True):
        if a.ndim != 1 or a.dtype.kind not in "iu" or (a.size and (a.min() < 0 or a.max() >= n_vertices)):
            raise ModelError(
                f"{os.fspath(path)}: {side}_contour must list vertex indices in [0, {n_vertices})"
            )
    return sides[0].astype(np.int64), sides[1].astype(np.int64)



__all__ = ["read_landmark_mapping", "read_model_contours"]
