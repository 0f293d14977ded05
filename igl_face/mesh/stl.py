"""STL meshes: binary and ascii reading (coincident corners welded into vertices), and writing."""

from __future__ import annotations

import re

import numpy as np

from igl_face.errors import MeshError
from igl_face.mesh.parsing import _check_finite, _floats, _rows, _text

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
