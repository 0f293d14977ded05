"""PLY meshes: ascii and binary (both byte orders) reading, and writing, with numpy only."""

from __future__ import annotations

import re

import numpy as np

from igl_face.errors import MeshError
from igl_face.mesh.parsing import (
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
