"""Triangle mesh files in Python/numpy: OBJ, OFF, PLY (ASCII, binary little/big endian), STL.

``read(path) -> (V, F)`` and ``write(path, V, F)`` choose the format by extension. Reading never goes
through a native reader (``igl.read_triangle_mesh`` aborts the process on some malformed PLY files):
text is split into tokens and converted by numpy in one go, binary PLY and STL are viewed with
``np.frombuffer`` over structured dtypes. Every problem with a file (empty, truncated, garbage, counts in
a header that do not match the data, non-finite coordinates, out-of-range indices, faces that are not
triangles, text that is not UTF-8) raises one ``MeshError`` naming the file and the problem.

Only geometry is read: OBJ ``v`` and ``f`` statements (``f a/b/c`` forms and negative, relative indices;
other statements are skipped), OFF vertex and face lines (colours ignored), PLY ``vertex`` ``x y z`` and
``face`` ``vertex_indices``/``vertex_index`` (other properties and elements skipped), STL facets (the
triangle soup is welded by merging exactly equal vertices, in order of first appearance).
"""

from __future__ import annotations

import os
import re

import numpy as np

from igl_face.errors import IglFaceError, MeshError
from igl_face.files import atomic_path, read_input
from igl_face.mesh import validate_arrays
from igl_face.mesh.parsing import (
    _SLASH,
    _SLASH_B,
    _WORD,
    _block,
    _check_finite,
    _check_range,
    _fast_floats,
    _floats,
    _int_table,
    _ints,
    _is_int,
    _line_starts,
    _rows,
    _text,
    _uniform,
)
from igl_face.mesh.ply import _ply_bytes, _read_ply
from igl_face.mesh.stl import _read_stl, _stl_bytes

FORMATS = (".obj", ".off", ".ply", ".stl")


# ---- public API ---------------------------------------------------------------------------
def read(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh.

    Parameters
    ----------
    path : an ``.obj``, ``.off``, ``.ply`` or ``.stl`` file

    Returns
    -------
    V : (n,3) float64, F : (m,3) int64 with indices in ``[0, n)``.

    Raises ``MeshError`` naming the file and the problem for any malformed or unreadable file.
    """
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    if ext not in _READERS:
        raise MeshError(f"{p}: unknown mesh format {ext or '(no extension)'!r}; use {', '.join(FORMATS)}")
    data = read_input(p, MeshError)
    if not data.strip():
        raise MeshError(f"{p}: the file is empty")
    try:
        V, F = _READERS[ext](data, p)
    except MeshError:
        raise
    except (ValueError, TypeError, IndexError, OverflowError, MemoryError) as exc:  # a last safety net
        raise MeshError(f"{p}: malformed {ext[1:].upper()} file: {exc}") from None
    return validate_arrays(V, F, source=p)


def write(
    path: str | os.PathLike[str],
    V: np.ndarray,
    F: np.ndarray,
    *,
    binary: bool = True,
    byteorder: str = "<",
) -> None:
    """Write a triangle mesh atomically, in the format named by the extension.

    Parameters
    ----------
    V : (n,3) float, F : (m,3) int
    binary : PLY and STL only: binary (default) or ASCII. OBJ and OFF are always text.
    byteorder : binary PLY only: ``"<"`` little endian (default) or ``">"`` big endian.

    Text formats write each coordinate's shortest round-trip decimal, and binary PLY writes
    ``double`` coordinates, so ``read(write(V, F))`` returns ``V`` and ``F`` exactly; binary STL
    stores ``float32`` coordinates (the format's only type) and repeats vertices per triangle.
    """
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    if ext not in _READERS:
        raise MeshError(f"{p}: unknown mesh format {ext or '(no extension)'!r}; use {', '.join(FORMATS)}")
    if byteorder not in ("<", ">"):
        raise MeshError(f"byteorder must be '<' or '>', got {byteorder!r}")
    V, F = validate_arrays(V, F, source="mesh to write")
    if ext == ".obj":
        data = _obj_bytes(V, F)
    elif ext == ".off":
        data = _off_bytes(V, F)
    elif ext == ".ply":
        data = _ply_bytes(V, F, binary, byteorder)
    else:
        data = _stl_bytes(V, F, binary)
    try:
        with atomic_path(p) as tmp:
            tmp.write_bytes(data)
    except OSError as exc:
        raise IglFaceError(f"cannot write {p}: {exc.strerror or exc}") from None


def _read_obj(data: bytes, path: str) -> tuple[np.ndarray, np.ndarray]:
    text = _text(data, path, "OBJ")
    starts = _line_starts(data)
    b = np.frombuffer(data, np.uint8)
    c0 = b[starts]
    c1 = b[np.minimum(starts + 1, len(b) - 1)]
    letter = ((c0 | 32) >= 97) & ((c0 | 32) <= 122)
    if np.all(letter | (c0 == 35) | (c0 == 10) | (c0 == 13) | (c0 == 95)):
        isv = (c0 == 118) & (c1 == 32)
        isf = (c0 == 102) & (c1 == 32)
        nv, nf = int(isv.sum()), int(isf.sum())
        vt = _block(data, starts, isv).split()
        fb = _block(data, starts, isf)
        if b"/" in fb:
            fb = _SLASH_B.sub(b"", fb)
        fb = (b"\n" + fb).replace(b"\nf ", b"\n  ")[1:]  # every line of the block starts with "f "
        idx = _int_table(fb, 3) if nf else None
        if nv and idx is not None and len(idx) == nf and len(vt) == 4 * nv and vt[0::4].count(b"v") == nv:
            del vt[0::4]
            V = _fast_floats(vt)
            if V is not None:
                V = V.reshape(-1, 3)
                F = idx - 1
                if (idx < 0).any():
                    before = np.cumsum(isv)[isf][:, None]
                    F = np.where(idx < 0, before + idx, F)
                if np.isfinite(V).all() and (idx != 0).all() and F.min() >= 0 and F.max() < nv:
                    return V, F
    return _read_obj_lines(text, path)


def _read_obj_lines(text: str, path: str) -> tuple[np.ndarray, np.ndarray]:
    """The line-by-line reader: slower, handles every form, and locates every problem."""
    lines = text.splitlines()
    v_lines: list[str] = []
    v_no: list[int] = []
    f_lines: list[str] = []
    f_no: list[int] = []
    f_nv: list[int] = []
    for no, line in enumerate(lines, 1):
        s = line.lstrip()
        if not s or s[0] == "#":
            continue
        if "#" in s:
            s = s.split("#", 1)[0]
        if s[0] == "v" and s[1:2] in (" ", "\t"):
            v_lines.append(s)
            v_no.append(no)
        elif s[0] == "f" and s[1:2] in (" ", "\t"):
            f_lines.append(s)
            f_no.append(no)
            f_nv.append(len(v_lines))
        else:
            head = s.split(None, 1)[0]
            if not _WORD.match(head):
                raise MeshError(f"{path}: line {no}: not an OBJ statement: {s[:40]!r}")
    if not v_lines:
        raise MeshError(f"{path}: no vertices ('v' lines) in this OBJ file")
    if not f_lines:
        raise MeshError(f"{path}: no faces ('f' lines) in this OBJ file")

    vt = [s.split() for s in v_lines]
    vlen = np.fromiter(map(len, vt), np.int64, len(vt))
    short = np.flatnonzero(vlen < 4)
    if short.size:
        i = int(short[0])
        raise MeshError(f"{path}: line {v_no[i]}: a vertex needs 3 coordinates: {v_lines[i][:60]!r}")
    V = _floats([c for t in vt for c in t[1:4]], path, "vertex coordinates").reshape(-1, 3)
    _check_finite(V, path, v_no)

    ft = [s.split() for s in f_lines]
    flen = np.fromiter(map(len, ft), np.int64, len(ft))
    odd = np.flatnonzero(flen != 4)
    if odd.size:
        i = int(odd[0])
        raise MeshError(
            f"{path}: line {f_no[i]}: faces must be triangles, this face has {flen[i] - 1} vertices"
            + (f" ({int(odd.size)} such faces)" if odd.size > 1 else "")
        )
    idx_text = _SLASH.sub("", " ".join(" ".join(t[1:]) for t in ft))
    idx = _ints(idx_text.split(), path, "face indices").reshape(-1, 3)
    zero = np.flatnonzero((idx == 0).any(axis=1))
    if zero.size:
        raise MeshError(f"{path}: line {f_no[zero[0]]}: OBJ indices start at 1, found 0")
    nv = np.asarray(f_nv, np.int64)[:, None]
    F = np.where(idx < 0, nv + idx, idx - 1)
    rel_bad = np.flatnonzero(((idx < 0) & (F < 0)).any(axis=1))
    if rel_bad.size:
        i = int(rel_bad[0])
        raise MeshError(
            f"{path}: line {f_no[i]}: relative index reaches before the first vertex "
            f"({int(nv[i, 0])} vertices precede it)"
        )
    _check_range(F, len(V), path, f_no)
    return V, F


def _obj_bytes(V: np.ndarray, F: np.ndarray) -> bytes:
    text = "# written by igl-face\n" + _rows("v %r %r %r\n", V) + _rows("f %d %d %d\n", F + 1)
    return text.encode("ascii")


# ---- OFF ----------------------------------------------------------------------------------
_OFF_HEAD = re.compile(r"(ST)?C?N?OFF\Z")


def _read_off(data: bytes, path: str) -> tuple[np.ndarray, np.ndarray]:
    text = _text(data, path, "OFF")
    body = data.rstrip()
    if b"#" not in body:
        starts = _line_starts(body)
        head = body[: starts[1] if len(starts) > 1 else len(body)].split()
        h = 1
        if len(head) == 1 and len(starts) > 2:
            head += body[starts[1]:starts[2]].split()
            h = 2
        if len(head) == 4 and head[0] == b"OFF" and all(x.isdigit() for x in head[1:]):
            nv, nf = int(head[1]), int(head[2])
            if nv > 0 and nf > 0 and len(starts) == h + nv + nf:
                vt = _uniform(body[starts[h]:starts[h + nv]], 3)
                ft = _int_table(body[starts[h + nv]:], 4)
                if vt is not None and ft is not None and len(ft) == nf and (ft[:, 0] == 3).all():
                    V, F = _fast_floats(vt), ft[:, 1:]
                    if V is not None:
                        V = V.reshape(-1, 3)
                        if np.isfinite(V).all() and F.min() >= 0 and F.max() < nv:
                            return V, F
    return _read_off_lines(text, path)


def _read_off_lines(text: str, path: str) -> tuple[np.ndarray, np.ndarray]:
    """The line-by-line reader: comments, colours, and a precise message for every problem."""
    raw = text.splitlines()
    lines: list[str] = []
    nos: list[int] = []
    for no, line in enumerate(raw, 1):
        s = line.split("#", 1)[0].strip()
        if s:
            lines.append(s)
            nos.append(no)
    if not lines:
        raise MeshError(f"{path}: the file is empty")
    head = lines[0].split()
    if not _OFF_HEAD.match(head[0]):
        raise MeshError(f"{path}: not an OFF file (the first line is {lines[0][:30]!r}, expected 'OFF')")
    counts = head[1:]
    pos = 1
    if not counts:
        if len(lines) < 2:
            raise MeshError(f"{path}: truncated: no vertex and face counts after 'OFF'")
        counts, pos = lines[1].split(), 2
    if len(counts) < 2 or not all(_is_int(c) and int(c) >= 0 for c in counts[:3]):
        raise MeshError(f"{path}: line {nos[pos - 1]}: expected vertex, face and edge counts, got {counts!r}")
    nv, nf = int(counts[0]), int(counts[1])
    if nv == 0:
        raise MeshError(f"{path}: the header says the mesh has no vertices")
    if nf == 0:
        raise MeshError(f"{path}: the header says the mesh has no faces")
    have = len(lines) - pos
    if have < nv + nf:
        raise MeshError(
            f"{path}: truncated: the header promises {nv} vertices and {nf} faces "
            f"({nv + nf} lines), the file has {have} data lines"
        )
    if have > nv + nf:
        raise MeshError(
            f"{path}: the header promises {nv} vertices and {nf} faces but the file has {have - nv - nf} "
            f"more data lines (line {nos[pos + nv + nf]}): wrong counts in the header"
        )
    vt = [s.split() for s in lines[pos:pos + nv]]
    vlen = np.fromiter(map(len, vt), np.int64, nv)
    short = np.flatnonzero(vlen < 3)
    if short.size:
        i = int(short[0])
        raise MeshError(f"{path}: line {nos[pos + i]}: a vertex needs 3 coordinates (or a count is wrong)")
    V = _floats([c for t in vt for c in t[:3]], path, "vertex coordinates").reshape(-1, 3)
    _check_finite(V, path, nos[pos:pos + nv])
    fpos = pos + nv
    ft = [s.split() for s in lines[fpos:fpos + nf]]
    ks = [t[0] for t in ft]
    odd = [i for i, k in enumerate(ks) if k != "3"]
    if odd:
        i = odd[0]
        what = f"has {ks[i]} vertices" if _is_int(ks[i]) else f"starts with {ks[i][:20]!r}, not a count"
        raise MeshError(f"{path}: line {nos[fpos + i]}: faces must be triangles, this face {what}")
    flen = np.fromiter(map(len, ft), np.int64, nf)
    short = np.flatnonzero(flen < 4)
    if short.size:
        raise MeshError(f"{path}: line {nos[fpos + int(short[0])]}: a triangle needs 3 vertex indices")
    F = _ints([c for t in ft for c in t[1:4]], path, "face indices").reshape(-1, 3)
    _check_range(F, nv, path, nos[fpos:fpos + nf])
    return V, F


def _off_bytes(V: np.ndarray, F: np.ndarray) -> bytes:
    return (f"OFF\n{len(V)} {len(F)} 0\n" + _rows("%r %r %r\n", V) + _rows("3 %d %d %d\n", F)).encode("ascii")


_READERS = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply, ".stl": _read_stl}
