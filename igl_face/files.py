"""Files in and out: whole-file reads with one clear error, and atomic writes.

Inputs are read in one call that turns any OS error into the caller's ``IglFaceError`` subclass,
naming the file. Outputs are written to a temporary file in the same folder, then ``os.replace``d:
a crash or an error half-way leaves no half-written output, and an output path that names one of
the command's inputs is refused before anything is written.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from igl_face.errors import IglFaceError


def read_input(path: str | os.PathLike[str], error: type[IglFaceError] = IglFaceError) -> bytes:
    """The bytes of the file at ``path``; a missing or unreadable file raises ``error`` naming it."""
    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            return fh.read()
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None


def refuse_overwrite(out: str | os.PathLike[str], *inputs: str | os.PathLike[str] | None) -> None:
    """Raise ``IglFaceError`` if ``out`` is the same file as any of ``inputs``."""
    o = Path(out).expanduser().resolve()
    for i in inputs:
        if i is None:
            continue
        p = Path(i).expanduser().resolve()
        if o == p or (o.exists() and p.exists() and os.path.samefile(o, p)):
            raise IglFaceError(f"output {os.fspath(out)!r} is an input; refusing to overwrite it")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary name keeps ``path``'s suffix, so writers that choose a format by extension work.
    """
    target = Path(path).expanduser()
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise IglFaceError(f"cannot write {os.fspath(path)!r}: folder {os.fspath(parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix, dir=parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))
