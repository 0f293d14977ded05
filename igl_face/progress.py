"""Progress bars and one-time notices for long work, off when nobody watches.

``progress(iterable, total=n, desc="...")`` wraps tqdm: the bar is drawn on stderr only when
stdout is a terminal and neither ``quiet=True`` nor ``IGL_FACE_QUIET=1`` is set, so that scripts,
pipes and tests see no bar. ``download_bar(total_bytes, desc)`` is the same for byte counts.
``announce_compilation(command)`` says once, before a command's first run with the compiled (numba)
kernels as they are now, that compiling takes a while, instead of a silent pause;
``mark_kernels_cached(command)`` records that the command ran to the end.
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


KERNEL_MODULES = ("igl_face.deform.arap", "igl_face.deform.laplacian", "igl_face.deform.quadratic",
                  "igl_face.deform.rotations", "igl_face.fitting.dense_kernels", "igl_face.fitting.gn_kernel",
                  "igl_face.fitting.texture", "igl_face.image.raster")
"""The core's modules with compiled (numba) kernels (a test keeps the list complete)."""


def _kernel_stamp() -> str:
    """What numba's cache entries depend on: its version, Python's, and each kernel module's source
    file (path, size, modification time), read without importing the modules."""
    import hashlib
    import importlib.metadata
    import importlib.util

    parts = [sys.version, importlib.metadata.version("numba")]
    for name in KERNEL_MODULES:
        spec = importlib.util.find_spec(name)
        origin = spec.origin if spec is not None and spec.origin else name
        st = os.stat(origin)
        parts.append(f"{origin}:{st.st_size}:{st.st_mtime_ns}")
    return hashlib.sha1("\n".join(parts).encode()).hexdigest()[:16]


def _marker(command: str) -> str:
    from igl_face.kernel_cache import FOLDER

    return os.path.join(FOLDER, f"igl-face-{command}-{_kernel_stamp()}.done")


def kernels_cached(command: str) -> bool:
    """Whether ``command`` has run to the end since its kernels' sources last changed (numba's
    cache then holds what it compiles; a kernel that never ran here, a parallel variant say, has no
    cache entry of its own to look for)."""
    return os.path.exists(_marker(command))


def mark_kernels_cached(command: str) -> None:
    """Record that ``command`` ran to the end (its kernels are in numba's cache); never fails."""
    try:
        path = _marker(command)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w", encoding="utf-8") as f:
            f.write("compiled\n")
    except OSError:
        pass


def announce_compilation(command: str, quiet: bool = False) -> bool:
    """Print ``COMPILE_NOTICE`` once (to stderr) when ``command``'s kernels will be compiled (it has
    not run to the end since they changed); return whether."""
    global _announced
    if _announced or not enabled(quiet):
        return False
    try:
        cached = kernels_cached(command)
    except Exception:  # an unreadable cache folder or module metadata: say nothing rather than fail
        return False
    if cached:
        return False
    _announced = True
    print(f"igl-face: {COMPILE_NOTICE}", file=sys.stderr, flush=True)
    return True


__all__ = ["COMPILE_NOTICE", "KERNEL_MODULES", "announce_compilation", "download_bar", "enabled",
           "kernels_cached", "mark_kernels_cached", "progress", "set_quiet"]
