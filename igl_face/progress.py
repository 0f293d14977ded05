"""Progress bars and one-time notices for long work, off when nobody watches.

``progress(iterable, total=n, desc="...")`` wraps tqdm: the bar is drawn on stderr only when
stdout is a terminal and neither ``quiet=True`` nor ``IGL_FACE_QUIET=1`` is set, so that scripts,
pipes and tests see no bar. ``download_bar(total_bytes, desc)`` is the same for byte counts.
``announce_compilation()`` says once, before the first use of the compiled (numba) kernels when
their on-disk cache is empty, that compiling takes a while, instead of a silent pause.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")

ENV_QUIET = "IGL_FACE_QUIET"
COMPILE_NOTICE = "compiling kernels, about 20 s, cached afterwards"

_quiet_override: bool | None = None
_announced = False


def set_quiet(quiet: bool | None) -> None:
    """Force progress output off (``True``), or back to automatic (``None``)."""
    global _quiet_override
    _quiet_override = quiet


def enabled(quiet: bool = False) -> bool:
    """Whether progress bars and notices are shown: stdout is a terminal and nothing silences them."""
    if quiet or _quiet_override or os.environ.get(ENV_QUIET, "") not in ("", "0"):
        return False
    try:
        return sys.stdout.isatty()
    except (AttributeError, ValueError):
        return False


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str = "",
             quiet: bool = False, unit: str = "it") -> Iterator[T]:
    """Iterate ``iterable`` with a progress bar on stderr when ``enabled(quiet)``."""
    if not enabled(quiet):
        yield from iterable
        return
    from tqdm import tqdm

    with tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr, leave=False) as bar:
        yield from bar


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def download_bar(total: int | None, desc: str, *, quiet: bool = False) -> Any:
    """A context manager with ``update(nbytes)``: a byte-count bar, or nothing when not ``enabled``."""
    if not enabled(quiet):
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="B", unit_scale=True, unit_divisor=1024, file=sys.stderr,
                leave=False)


def kernels_cached() -> bool:
    """Whether every compiled kernel of the core has an on-disk cache entry (or is compiled already)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    for name in ("igl_face.deform.rotations", "igl_face.deform.arap", "igl_face.deform.laplacian",
                 "igl_face.image.raster", "igl_face.fitting.gn_kernel"):
        module = importlib.import_module(name)
        for obj in vars(module).values():
            if not isinstance(obj, CPUDispatcher) or obj.overloads:
                continue
            cache = getattr(obj, "_cache", None)
            index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)
            if index is None or not os.path.exists(index):
                return False
    return True


def announce_compilation(quiet: bool = False) -> bool:
    """Print ``COMPILE_NOTICE`` once (to stderr) when the kernels will be compiled; return whether."""
    global _announced
    if _announced or not enabled(quiet):
        return False
    try:
        cached = kernels_cached()
    except Exception:  # a numba without these internals: say nothing rather than fail
        return False
    if cached:
        return False
    _announced = True
    print(f"igl-face: {COMPILE_NOTICE}", file=sys.stderr, flush=True)
    return True


__all__ = ["COMPILE_NOTICE", "announce_compilation", "download_bar", "enabled", "progress", "set_quiet"]
