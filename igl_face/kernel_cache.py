"""Where numba caches igl-face's compiled kernels: the per-user cache, ``.../igl-face/numba``.

Imported first by ``igl_face`` (before any module that compiles), so that numba reads it. Not
beside the installed sources: site-packages may be read-only, and cache files numba leaves there
outlive an uninstall (a folder ``igl_face`` holding only caches then shadows a later editable
install as a namespace package). A ``NUMBA_CACHE_DIR`` set by the user wins.
"""

from __future__ import annotations

import os
import sys

import platformdirs

FOLDER = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(platformdirs.user_cache_dir("igl-face"), "numba")
"""The folder numba caches compiled kernels in."""

if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = FOLDER
    if "numba" in sys.modules:  # imported before igl-face: numba has read its configuration already
        _config = sys.modules["numba"].config
        if not getattr(_config, "CACHE_DIR", ""):
            _config.CACHE_DIR = FOLDER
