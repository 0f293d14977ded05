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


# ---- PLY ----------------------------------------------------------------------------------
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


class _Element:
    def __init__(self, name: str, count: int) -> None:
        self.name = name
        self.count = count
        self.props: list[tuple[str, str, str | None]] = []  # (name, type, list-count type or None)

    @property
    def has_lists(self) -> bool:
        return any(c is not None for _, _, c in self.props)


def _ply_header(data: bytes, path: str) -> tuple[str, list[_Element], int]:
    if not data.startswith(b"ply"):
        raise MeshError(f"{path}: not a PLY file (it does not start with 'ply')")
    m = re.search(rb"end_header[ \t]*\r?\n", data)
    if m is None:
        raise MeshError(f"{path}: truncated or not a PLY file: no 'end_header' line")
    try:
        header = data[: m.start()].decode("ascii")
    except UnicodeDecodeError:
        raise MeshError(f"{path}: the PLY header is not ASCII text") from None
    fmt = None
    elements: list[_Element] = []
    for no, line in enumerate(header.splitlines(), 1):
        t = line.split()
        if not t or t[0] in ("ply", "comment", "obj_info"):
            continue
        if t[0] == "format":
            if len(t) != 3 or t[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise MeshError(f"{path}: header line {no}: unknown PLY format {line.strip()!r}")
            fmt = t[1]
        elif t[0] == "element":
            if len(t) != 3 or not _is_int(t[2]) or int(t[2]) < 0:
                raise MeshError(f"{path}: header line {no}: bad element line {line.strip()!r}")
            elements.append(_Element(t[1], int(t[2])))
        elif t[0] == "property":
            if not elements:
                raise MeshError(f"{path}: header line {no}: property before any element")
            if len(t) == 5 and t[1] == "list" and t[2] in _PLY_TYPES and t[3] in _PLY_TYPES:
                elements[-1].props.append((t[4], _PLY_TYPES[t[3]], _PLY_TYPES[t[2]]))
            elif len(t) == 3 and t[1] in _PLY_TYPES:
                elements[-1].props.append((t[2], _PLY_TYPES[t[1]], None))
            else:
                raise MeshError(f"{path}: header line {no}: bad property line {line.strip()!r}")
        else:
            raise MeshError(f"{path}: header line {no}: unknown PLY header line {line.strip()!r}")
    if fmt is None:
        raise MeshError(f"{path}: the PLY header has no 'format' line")
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise MeshError(f"{path}: the PLY file has no 'vertex' element")
    if "face" not in names:
        raise MeshError(f"{path}: the PLY file has no 'face' element")
    vert = elements[names.index("vertex")]
    if not {"x", "y", "z"} <= {n for n, _, c in vert.props if c is None}:
        raise MeshError(f"{path}: the PLY vertex element lacks scalar x, y, z properties")
    face = elements[names.index("face")]
    if not [n for n, _, c in face.props if c is not None and n in ("vertex_indices", "vertex_index")]:
        raise MeshError(f"{path}: the PLY face element has no 'vertex_indices' list property")
    return fmt, elements, m.end()


def _face_prop(el: _Element) -> str:
    return next(n for n, _, c in el.props if c is not None and n in ("vertex_indices", "vertex_index"))


def _read_ply(data: bytes, path: str) -> tuple[np.ndarray, np.ndarray]:
    fmt, elements, start = _ply_header(data, path)
    if fmt == "ascii":
        V, F = _read_ply_ascii(data[start:], elements, path)
    else:
        V, F = _read_ply_binary(data, start, elements, "<" if fmt == "binary_little_endian" else ">", path)
    if len(V) == 0:
        raise MeshError(f"{path}: the PLY file has no vertices")
    if len(F) == 0:
        raise MeshError(f"{path}: the PLY file has no faces")
    _check_finite(V, path)
    _check_range(F, len(V), path)
    return V, F


def _ply_record(data: bytes, pos: int, el: _Element, bo: str, path: str) -> tuple[np.dtype, dict[int, int]]:
    """The record dtype of ``el``, each list property's length read from the first record."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    lengths: dict[int, int] = {}
    off = pos
    for j, (_, typ, cnt) in enumerate(el.props):
        if cnt is None:
            fields.append((f"p{j}", bo + typ))
            off += np.dtype(typ).itemsize
            continue
        size = np.dtype(cnt).itemsize
        if el.count == 0:
            k = 3
        elif off + size > len(data):
            raise MeshError(f"{path}: truncated: the file ends inside the first {el.name} record")
        else:
            k = int(np.frombuffer(data, bo + cnt, 1, off)[0])
        lengths[j] = k
        fields += [(f"p{j}n", bo + cnt), (f"p{j}", bo + typ, (k,))]
        off += size + k * np.dtype(typ).itemsize
    return np.dtype(fields), lengths


def _read_ply_binary(
    data: bytes, start: int, elements: list[_Element], bo: str, path: str
) -> tuple[np.ndarray, np.ndarray]:
    pos = start
    V = F = None
    for ei, el in enumerate(elements):
        is_face = el.name == "face"
        dt, lengths = _ply_record(data, pos, el, bo, path)
        if is_face and lengths[[n for n, _, _ in el.props].index(_face_prop(el))] != 3:
            k = lengths[[n for n, _, _ in el.props].index(_face_prop(el))]
            raise MeshError(f"{path}: face 0 has {k} vertices: faces must be triangles")
        need = dt.itemsize * el.count
        have = len(data) - pos
        if need > have and not lengths:
            raise MeshError(
                f"{path}: truncated: the header promises {el.count} {el.name} records "
                f"({need} bytes), {max(have, 0)} bytes are left"
            )
        count = min(el.count, have // dt.itemsize) if dt.itemsize else el.count
        rec = np.frombuffer(data, dtype=dt, count=count, offset=pos)
        for j, k in lengths.items():
            odd = np.flatnonzero(rec[f"p{j}n"] != k)
            if odd.size or count < el.count:
                i = int(odd[0]) if odd.size else count
                if is_face and el.props[j][0] == _face_prop(el):
                    if not odd.size:
                        raise MeshError(f"{path}: truncated: the file ends after {count} of {el.count} faces")
                    raise MeshError(
                        f"{path}: face {i} has {int(rec[f'p{j}n'][i])} vertices: faces must be triangles "
                        "(or the data does not match the header)"
                    )
                if ei == len(elements) - 1 and not is_face:
                    return V, F  # a trailing element of varying lists that we do not need
                raise MeshError(
                    f"{path}: PLY {el.name} record {i}: list property {el.props[j][0]!r} changes length "
                    "or the file is truncated; only constant-length lists are supported"
                )
        pos += need
        if el.name == "vertex":
            keys = {n: f"p{j}" for j, (n, _, c) in enumerate(el.props) if c is None}
            V = np.stack([rec[keys[a]].astype(np.float64) for a in "xyz"], axis=1)
        elif is_face:
            j = [n for n, _, _ in el.props].index(_face_prop(el))
            F = rec[f"p{j}"].astype(np.int64)
    rest = data[pos:]
    if rest.strip(b" \t\r\n\x00"):
        raise MeshError(f"{path}: {len(rest)} bytes follow the last element: the header's counts are wrong")
    return V, F


def _read_ply_ascii(body: bytes, elements: list[_Element], path: str) -> tuple[np.ndarray, np.ndarray]:
    text = _text(body, path, "PLY")
    data = body.rstrip()
    starts = np.concatenate([_line_starts(data), [len(data) + 1]])
    if len(starts) - 1 == sum(e.count for e in elements):
        pos, V, F = 0, None, None
        for el in elements:
            block = data[starts[pos]:starts[pos + el.count] - 1]
            pos += el.count
            if el.name == "vertex" and not el.has_lists and el.count:
                t = _uniform(block, len(el.props))
                cols = [[n for n, _, _ in el.props].index(a) for a in "xyz"]
                x = None if t is None else _fast_floats(t)
                V = None if x is None else x.reshape(el.count, -1)[:, cols]
            elif el.name == "face" and len(el.props) == 1 and el.count:
                x = _int_table(block, 4)
                if x is not None and len(x) == el.count and (x[:, 0] == 3).all():
                    F = x[:, 1:]
        if V is not None and F is not None:
            return V, F
    return _read_ply_ascii_lines(text, elements, path)


def _read_ply_ascii_lines(text: str, elements: list[_Element], path: str) -> tuple[np.ndarray, np.ndarray]:
    """The line-by-line reader: any property layout, and a precise message for every problem."""
    lines = [s for s in text.splitlines() if s.strip()]
    pos = 0
    V = F = None
    for el in elements:
        rows = lines[pos:pos + el.count]
        if len(rows) < el.count:
            raise MeshError(
                f"{path}: truncated: the header promises {el.count} {el.name} lines, {len(rows)} are left"
            )
        pos += el.count
        if el.name == "vertex":
            if el.has_lists:
                raise MeshError(f"{path}: PLY vertex element with list properties is not supported")
            tt = [s.split() for s in rows]
            np_ = len(el.props)
            bad = [i for i, t in enumerate(tt) if len(t) != np_]
            if bad:
                raise MeshError(
                    f"{path}: vertex {bad[0]} has {len(tt[bad[0]])} values, the header declares {np_}"
                )
            cols = [[n for n, _, _ in el.props].index(a) for a in "xyz"]
            V = _floats([t[c] for t in tt for c in cols], path, "vertex coordinates").reshape(-1, 3)
        elif el.name == "face":
            j = [n for n, _, _ in el.props].index(_face_prop(el))
            if any(c is not None for n, _, c in el.props[:j]):
                raise MeshError(f"{path}: PLY face element has a list before vertex_indices; not supported")
            tt = [s.split() for s in rows]
            bad = [i for i, t in enumerate(tt) if len(t) <= j or t[j] != "3" or len(t) < j + 4]
            if bad:
                i = bad[0]
                t = tt[i]
                k = t[j] if len(t) > j else "no"
                raise MeshError(f"{path}: face {i} ({' '.join(t)[:40]!r}) has {k} vertices: faces must be "
                                "triangles (or the data does not match the header)")
            F = _ints([c for t in tt for c in t[j + 1:j + 4]], path, "face indices").reshape(-1, 3)
    if len(lines) > pos:
        raise MeshError(
            f"{path}: {len(lines) - pos} lines follow the last element: the counts in the header are wrong"
        )
    return V, F


def _ply_bytes(V: np.ndarray, F: np.ndarray, binary: bool, bo: str) -> bytes:
    fmt = ("binary_little_endian" if bo == "<" else "binary_big_endian") if binary else "ascii"
    head = (
        f"ply\nformat {fmt} 1.0\ncomment written by igl-face\n"
        f"element vertex {len(V)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    if not binary:
        return head + (_rows("%r %r %r\n", V) + _rows("3 %d %d %d\n", F)).encode("ascii")
    if F.max() >= 2**31:
        raise MeshError("mesh too large for a PLY file with int indices")
    frec = np.empty(len(F), dtype=[("n", "u1"), ("i", bo + "i4", (3,))])
    frec["n"] = 3
    frec["i"] = F
    return head + V.astype(bo + "f8").tobytes() + frec.tobytes()


# ---- STL ----------------------------------------------------------------------------------
_STL_DT = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _read_stl(data: bytes, path: str) -> tuple[np.ndarray, np.ndarray]:
    if len(data) >= 84:
        n = int(np.frombuffer(data, "<u4", 1, 80)[0])
        if len(data) == 84 + 50 * n:
            if n == 0:
                raise MeshError(f"{path}: the binary STL file has no triangles")
            rec = np.frombuffer(data, _STL_DT, n, 84)
            P = rec["v"].reshape(-1, 3).astype(np.float64)
            return _weld(P, path)
    if data.lstrip().startswith(b"solid") and b"\x00" not in data[:1024]:
        return _read_stl_ascii(data, path)
    if len(data) >= 84:
        n = int(np.frombuffer(data, "<u4", 1, 80)[0])
        raise MeshError(
            f"{path}: not a valid STL file: a binary STL with {n} triangles has {84 + 50 * n} bytes, "
            f"this file has {len(data)} (truncated, wrong count, or not an STL)"
        )
    raise MeshError(f"{path}: not an STL file (too short for binary, and it does not start with 'solid')")


_STL_WORDS = {0: "facet", 1: "normal", 5: "outer", 6: "loop", 7: "vertex", 11: "vertex", 15: "vertex",
              19: "endloop", 20: "endfacet"}


def _read_stl_ascii(data: bytes, path: str) -> tuple[np.ndarray, np.ndarray]:
    text = _text(data, path, "STL")
    t = text.split()
    try:
        i0 = t.index("facet")
    except ValueError:
        raise MeshError(f"{path}: the ASCII STL file has no facets") from None
    try:
        i1 = len(t) - 1 - t[::-1].index("endsolid")
    except ValueError:
        raise MeshError(f"{path}: truncated ASCII STL: no 'endsolid' after the last facet") from None
    body = t[i0:i1]
    n = len(body) // 21
    ok = len(body) == 21 * n and all(body[k::21].count(w) == n for k, w in _STL_WORDS.items())
    if not ok:
        k = 0
        while k < n and all(body[21 * k + j] == w for j, w in _STL_WORDS.items()):
            k += 1
        line = text.count("\n", 0, _nth_facet(text, k)) + 1
        raise MeshError(
            f"{path}: malformed or truncated ASCII STL at facet {k} (line {line}): each facet must be "
            "'facet normal nx ny nz / outer loop / 3 x vertex x y z / endloop / endfacet'"
        )
    cols = [_floats(body[k::21], path, "vertex coordinates") for k in (8, 9, 10, 12, 13, 14, 16, 17, 18)]
    return _weld(np.stack(cols, axis=1).reshape(-1, 3), path)


def _nth_facet(text: str, k: int) -> int:
    starts = [m.start() for m in re.finditer(r"\bfacet\b", text)]
    return starts[min(k, len(starts) - 1)] if starts else 0


def _weld(P: np.ndarray, path: str) -> tuple[np.ndarray, np.ndarray]:
    _check_finite(P, path)
    P = np.ascontiguousarray(P + 0.0)  # -0.0 and 0.0 are the same point
    bits = P.view(np.uint64)
    h = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15) ^ bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F) \
        ^ bits[:, 2] * np.uint64(0x165667B19E3779F9)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if not np.array_equal(P[first[inverse]], P):  # a hash collision: fall back to exact row sorting
        _, first, inverse = np.unique(P, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return P[first[order]], rank[inverse].reshape(-1, 3).astype(np.int64)


def _stl_bytes(V: np.ndarray, F: np.ndarray, binary: bool) -> bytes:
    T = V[F]
    N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    ln = np.linalg.norm(N, axis=1, keepdims=True)
    N = np.divide(N, ln, out=np.zeros_like(N), where=ln > 0)
    if binary:
        rec = np.zeros(len(F), _STL_DT)
        rec["n"] = N
        rec["v"] = T
        head = b"binary STL written by igl-face".ljust(80, b" ")
        return head + np.uint32(len(F)).astype("<u4").tobytes() + rec.tobytes()
    facet = ("facet normal %r %r %r\n outer loop\n" + "  vertex %r %r %r\n" * 3 + " endloop\nendfacet\n")
    body = _rows(facet, np.concatenate([N, T.reshape(-1, 9)], axis=1))
    return ("solid igl-face\n" + body + "endsolid igl-face\n").encode("ascii")


_READERS = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply, ".stl": _read_stl}
