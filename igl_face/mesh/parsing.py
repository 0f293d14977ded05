"""Tokenising and validation helpers shared by the mesh file readers (OBJ, OFF, PLY, STL)."""

from __future__ import annotations

import re

import numpy as np

from igl_face.errors import MeshError


# ---- helpers ------------------------------------------------------------------------------
def _text(data: bytes, path: str, what: str) -> str:
    if b"\x00" in data:
        raise MeshError(f"{path}: not a text {what} file (it contains binary data)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise MeshError(f"{path}: not a text {what} file: line {line} is not UTF-8 text") from None


def _floats(tokens: list[str], path: str, where: str) -> np.ndarray:
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise MeshError(f"{path}: {where}: {bad[:40]!r} is not a number") from None


def _ints(tokens: list[str], path: str, where: str) -> np.ndarray:
    try:
        return np.array(tokens, dtype=np.int64)
    except (ValueError, OverflowError):
        bad = next(t for t in tokens if not _is_int(t))
        raise MeshError(f"{path}: {where}: {bad[:40]!r} is not an integer index") from None


def _is_float(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def _is_int(t: str) -> bool:
    try:
        return abs(int(t)) < 2**62
    except ValueError:
        return False


def _check_finite(V: np.ndarray, path: str, lines: list[int] | np.ndarray | None = None) -> None:
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        at = f"line {lines[i]}: " if lines is not None else ""
        raise MeshError(f"{path}: {at}vertex {i} has a non-finite coordinate ({int(bad.sum())} such)")


def _check_range(F: np.ndarray, n: int, path: str, lines: list[int] | np.ndarray | None = None) -> None:
    bad = ((F < 0) | (n <= F)).any(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        at = f"line {lines[i]}: " if lines is not None else ""
        raise MeshError(
            f"{path}: {at}face {i} has vertex index out of range (the file has {n} vertices): "
            f"{F[i].tolist()}"
        )


def _rows(fmt: str, A: np.ndarray) -> str:
    """``fmt`` applied to each row of ``A`` (``%r`` writes a float's shortest round-trip form)."""
    return (fmt * len(A)) % tuple(A.ravel().tolist())


def _uniform(block: bytes, ncols: int) -> list[bytes] | None:
    """The tokens of ``block`` if each of its lines has exactly ``ncols`` tokens, else ``None``."""
    return block.split() if _has_columns(block, ncols) else None


def _int_table(block: bytes, ncols: int) -> np.ndarray | None:
    """``(lines, ncols) int64`` if each line of ``block`` holds exactly ``ncols`` integers, else ``None``."""
    if not _has_columns(block, ncols):
        return None
    try:
        x = np.fromstring(block, dtype=np.int64, sep=" ")  # C parsing; raises on anything not an integer
    except ValueError:
        return None
    lines = block.count(b"\n") + (not block.endswith(b"\n"))
    return x.reshape(-1, ncols) if x.size == ncols * lines else None


def _has_columns(block: bytes, ncols: int) -> bool:
    b = np.frombuffer(block, np.uint8)
    if len(b) == 0:
        return False
    nl = b == 10
    tok = ~(nl | (b == 32) | (b == 9) | (b == 13))
    start = tok & ~np.concatenate([[False], tok[:-1]])
    nlpos = np.flatnonzero(nl)
    n_lines = len(nlpos) + (0 if nl[-1] else 1)
    line = np.searchsorted(nlpos, np.flatnonzero(start))
    return bool((np.bincount(line, minlength=n_lines) == ncols).all())


# ---- OBJ ----------------------------------------------------------------------------------
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_SLASH = re.compile(r"/\S*")
_SLASH_B = re.compile(rb"/\S*")


def _fast_floats(t: list[bytes]) -> np.ndarray | None:
    try:
        return np.fromiter(map(float, t), np.float64, len(t))
    except ValueError:
        return None


def _line_starts(data: bytes) -> np.ndarray:
    b = np.frombuffer(data, np.uint8)
    starts = np.flatnonzero(b == 10) + 1
    starts = starts[starts < len(b)]
    return np.concatenate([[0], starts]).astype(np.int64)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(first, last + 1), ...]`` of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _block(data: bytes, starts: np.ndarray, mask: np.ndarray) -> bytes:
    ends = np.concatenate([starts[1:], [len(data)]])
    return b"\n".join(data[starts[i]:ends[j - 1]] for i, j in _runs(mask))
