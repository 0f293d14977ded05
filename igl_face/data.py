"""Where igl-face finds data: ``IGL_FACE_DATA`` first, then a per-user cache directory.

``IGL_FACE_DATA`` points at a folder laid out like the project's shared data (``sfm/``,
``faces/``, ``meshes/``). Downloaded models go to ``cache_dir()`` (``IGL_FACE_CACHE`` overrides it).
"""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs

ENV_DATA = "IGL_FACE_DATA"
ENV_CACHE = "IGL_FACE_CACHE"


def data_dir() -> Path | None:
    """The folder named by ``IGL_FACE_DATA``, or ``None`` when it is unset or missing."""
    d = os.environ.get(ENV_DATA)
    if not d:
        return None
    p = Path(d).expanduser()
    return p if p.is_dir() else None


def cache_dir() -> Path:
    """The per-user cache folder (created on demand by writers, not here)."""
    d = os.environ.get(ENV_CACHE)
    return Path(d).expanduser() if d else Path(platformdirs.user_cache_dir("igl-face"))


def search_dirs() -> list[Path]:
    """Data folders in the order they are searched."""
    dirs = [cache_dir()]
    d = data_dir()
    return [d, *dirs] if d is not None else dirs


def find(relpath: str) -> Path | None:
    """The first existing ``DIR/relpath`` over ``search_dirs()``, or ``None``."""
    for d in search_dirs():
        p = d / relpath
        if p.exists():
            return p
    return None
