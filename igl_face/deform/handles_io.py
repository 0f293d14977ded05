"""Handle files: JSON and libigl ``.dmat`` selections in, JSON out (``Handles.load`` / ``Handles.save``).

JSON (``.json``), either a list of handles::

    {"handles": [
        {"vertex": 12, "target": [0.1, 0.2, 0.3], "weight": 1.0, "group": 1},
        {"face": 40, "bary": [0.2, 0.3, 0.5], "target": [0.0, 1.0, 0.0]},
        {"vertices": [3, 4, 9], "bary": [0.5, 0.5, 0.0]}
    ]}

or the compact form::

    {"vertices": [12, 13], "targets": [[...], [...]], "weights": [1.0, 2.0], "groups": [1, 1]}

A handle sits on a vertex (``vertex``), on a surface point (``face`` index into ``F`` and
barycentric ``bary``), or on a point given by three vertices and barycentric weights (``vertices``
and ``bary``, the form ``write`` uses for surface points). ``target`` defaults to the handle's rest
position, ``group`` to 0; ``weight`` makes a handle soft and must then be given for every handle.
Top-level keys ``format`` (``"igl-face-handles"``) and ``version`` (1) are written by ``write``;
optional when reading, and a file with another format or version is refused.

libigl selection (``.dmat``): a text header ``cols rows`` then the values column by column, one
label per vertex: ``-1`` free, ``0`` fixed, ``1..k`` handle groups that move together. Every
labelled vertex becomes a handle at rest with ``group`` = its label; move groups with
``Handles.transformed`` or ``Handles.translated``.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from igl_face.deform.handles import Handles
from igl_face.errors import HandleError
from igl_face.files import read_input, write_text

FORMAT = "igl-face-handles"
SUPPORTED_VERSIONS = (1,)
"""The handle JSON's ``format`` and the ``version`` values this reader takes (files without them,
written by hand, are read as version 1)."""


def read(path: str | os.PathLike[str], V: np.ndarray, F: np.ndarray) -> Handles:
    """Read handles for the mesh ``V (n,3) float64``, ``F (m,3) int64`` from ``.json`` or ``.dmat``.

    Raises ``HandleError`` naming the file for any invalid content (out-of-range or duplicated
    handles, NaN targets, wrong shapes, a selection with the wrong number of labels).
    """
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    if ext not in (".json", ".dmat"):
        raise HandleError(f"{p}: unknown handle file format {ext or '(no extension)'!r}; use .json or .dmat")
    data = read_input(p, HandleError, document=True)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise HandleError(f"{p}: not a text file (not UTF-8)") from None
    try:
        handles = _read_dmat(text, V) if ext == ".dmat" else _read_json(text, V, F)
        if len(V):
            from igl_face.deform.handles import check_reach

            check_reach(V, handles.targets, "targets")
        return handles
    except HandleError as exc:
        raise HandleError(f"{p}: {exc}") from None


def write(path: str | os.PathLike[str], handles: Handles, F: np.ndarray | None = None) -> None:
    """Write ``handles`` as JSON, atomically.

    Vertex handles are written as ``{"vertex", "target", "group"[, "weight"]}``; surface points as
    ``{"face", "bary", ...}`` when ``F (m,3)`` is given and the point's vertices form a face of it,
    else as ``{"vertices", "bary", ...}``. Reading the file back gives the same handles exactly.
    """
    face_of: dict[tuple[int, ...], int] = {}
    if F is not None:
        face_of = {tuple(f): i for i, f in enumerate(np.asarray(F).tolist())}
    items = []
    for i in range(handles.k):
        item: dict[str, Any]
        verts = handles.vertex_ids[i].tolist()
        if handles.is_vertex[i]:
            item = {"vertex": verts[0]}
        elif tuple(verts) in face_of:
            item = {"face": face_of[tuple(verts)], "bary": handles.bary[i].tolist()}
        else:
            item = {"vertices": verts, "bary": handles.bary[i].tolist()}
        item["target"] = handles.targets[i].tolist()
        item["group"] = int(handles.groups[i])
        if handles.weights is not None:
            item["weight"] = float(handles.weights[i])
        items.append(item)
    doc = {"format": FORMAT, "version": SUPPORTED_VERSIONS[-1], "handles": items}
    write_text(path, json.dumps(doc, indent=1) + "\n")


# ---- .dmat --------------------------------------------------------------------------------
def read_dmat(path: str | os.PathLike[str]) -> np.ndarray:
    """A libigl ASCII ``.dmat`` matrix: ``(rows, cols) float64`` (``(rows,)`` when it has one column)."""
    p = os.fspath(path)
    try:
        text = read_input(p, HandleError, document=True).decode("utf-8")
    except UnicodeDecodeError:
        raise HandleError(f"{p}: not a text .dmat file") from None
    try:
        return _dmat_values(text)
    except HandleError as exc:
        raise HandleError(f"{p}: {exc}") from None


def _dmat_values(text: str) -> np.ndarray:
    tok = text.split()
    if len(tok) < 2:
        raise HandleError("empty or truncated .dmat file (no 'cols rows' header)")
    try:
        cols, rows = int(tok[0]), int(tok[1])
    except ValueError:
        raise HandleError(f"the .dmat header must be 'cols rows', got {' '.join(tok[:2])[:40]!r}") from None
    if cols == 0 and rows == 0:
        raise HandleError("binary .dmat files are not supported; write it as text")
    if cols <= 0 or rows <= 0:
        raise HandleError(f"the .dmat header gives a {rows}x{cols} matrix")
    vals = tok[2:]
    if len(vals) != rows * cols:
        raise HandleError(f"the .dmat header promises {rows}x{cols} values, found {len(vals)}")
    try:
        M = np.array(vals, dtype=np.float64)
    except ValueError:
        raise HandleError("the .dmat file has values that are not numbers") from None
    M = M.reshape(cols, rows).T
    return M[:, 0] if cols == 1 else M


def _read_dmat(text: str, V: np.ndarray) -> Handles:
    labels = _dmat_values(text)
    if labels.ndim != 1:
        raise HandleError(f"a selection must have one column of labels, this matrix has {labels.shape[1]}")
    if len(labels) != len(V):
        raise HandleError(f"the selection labels {len(labels)} vertices, the mesh has {len(V)}")
    if not np.isfinite(labels).all() or (labels != np.round(labels)).any() or labels.min() < -1:
        raise HandleError("selection labels must be integers: -1 free, 0 fixed, 1.. handle groups")
    labels = labels.astype(np.int64)
    idx = np.flatnonzero(labels >= 0)
    if idx.size == 0:
        raise HandleError("the selection labels no vertex (all are -1, free)")
    return Handles.at_rest(V, idx, groups=labels[idx])


# ---- JSON ---------------------------------------------------------------------------------
def _read_json(text: str, V: np.ndarray, F: np.ndarray) -> Handles:
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise HandleError("JSON nested too deeply (not a handle file)") from None
    except json.JSONDecodeError as exc:
        raise HandleError(f"not valid JSON: {exc.msg} at line {exc.lineno}") from None
    except HandleError:
        raise
    except ValueError as exc:  # an integer of thousands of digits
        raise HandleError(f"not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise HandleError("the JSON document must be an object with 'handles' or 'vertices'")
    if "format" in doc and doc["format"] != FORMAT:
        raise HandleError(f"format {doc['format']!r} is not a handle file ({FORMAT!r})")
    if "version" in doc and doc["version"] not in SUPPORTED_VERSIONS:
        raise HandleError(f"handle file version {doc['version']!r} is not supported (this igl-face reads "
                          f"{', '.join(map(str, SUPPORTED_VERSIONS))})")
    if "handles" in doc:
        items = doc["handles"]
        if not isinstance(items, list) or not items:
            raise HandleError("'handles' must be a non-empty list")
    elif "vertices" in doc:
        items = _compact_items(doc)
    else:
        raise HandleError("the JSON object needs a 'handles' list or a 'vertices' list")
    n = len(V)
    verts, bary, targets, weights, groups = [], [], [], [], []
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise HandleError(f"handle {k} is not an object")
        unknown = set(item) - {"vertex", "face", "vertices", "bary", "target", "weight", "group"}
        if unknown:
            raise HandleError(f"handle {k} has unknown keys {sorted(unknown)}")
        if "vertex" in item:
            i = _index(item["vertex"], n, f"handle {k}: vertex")
            v, b = [i, i, i], [1.0, 0.0, 0.0]
        elif "face" in item:
            f = _index(item["face"], len(F), f"handle {k}: face")
            v, b = [int(x) for x in F[f]], _vec(item.get("bary"), 3, f"handle {k}: bary")
        elif "vertices" in item:
            v = [_index(x, n, f"handle {k}: vertices") for x in _list(item["vertices"], 3, f"handle {k}")]
            b = _vec(item.get("bary"), 3, f"handle {k}: bary")
        else:
            raise HandleError(f"handle {k} needs 'vertex', 'face' or 'vertices'")
        if min(b) < 0 or abs(sum(b) - 1.0) > 1e-9:
            raise HandleError(f"handle {k}: bary must be >= 0 and sum to 1, got {b}")
        rest = np.asarray(b) @ V[v]
        t = _vec(item["target"], 3, f"handle {k}: target") if "target" in item else rest.tolist()
        verts.append(v)
        bary.append(b)
        targets.append(t)
        weights.append(item.get("weight"))
        g = item.get("group", 0)
        if not isinstance(g, int) or isinstance(g, bool):
            raise HandleError(f"handle {k}: group must be an integer, got {g!r}")
        groups.append(g)
    given = [w is not None for w in weights]
    if any(given) and not all(given):
        raise HandleError("either every handle has a 'weight' (soft handles) or none has (hard)")
    if all(given):
        for k, w in enumerate(weights):
            if not _is_number(w) or not w > 0:
                raise HandleError(f"handle {k}: weight must be a positive number, got {w!r}")
    V3 = np.asarray(verts, np.int64)
    vertex_rows = (V3[:, 0] == V3[:, 1]) & (V3[:, 1] == V3[:, 2])
    vals, counts = np.unique(V3[vertex_rows, 0], return_counts=True)
    if (counts > 1).any():
        raise HandleError(f"duplicated handle vertices: {vals[counts > 1][:10].tolist()}")
    return Handles(V3, np.asarray(bary, float), np.asarray(targets, float),
                   np.asarray(weights, float) if all(given) else None, np.asarray(groups, np.int64))


def _compact_items(doc: dict[str, Any]) -> list[dict[str, Any]]:
    verts = doc["vertices"]
    if not isinstance(verts, list) or not verts:
        raise HandleError("'vertices' must be a non-empty list of vertex indices")
    items: list[dict[str, Any]] = [{"vertex": v} for v in verts]
    for key, item_key in (("targets", "target"), ("weights", "weight"), ("groups", "group")):
        if key in doc:
            vals = doc[key]
            if not isinstance(vals, list) or len(vals) != len(verts):
                raise HandleError(f"'{key}' must be a list of {len(verts)} entries, one per vertex")
            for it, val in zip(items, vals, strict=True):
                it[item_key] = val
    unknown = set(doc) - {"vertices", "targets", "weights", "groups", "format", "version"}
    if unknown:
        raise HandleError(f"unknown keys {sorted(unknown)}")
    return items


def _reject_constant(name: str) -> float:
    raise HandleError(f"the JSON contains {name}; targets must be finite numbers")


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _index(x: object, n: int, what: str) -> int:
    if not isinstance(x, int) or isinstance(x, bool):
        raise HandleError(f"{what} must be an integer index, got {x!r}")
    if not 0 <= x < n:
        raise HandleError(f"{what} {x} is out of range [0, {n})")
    return x


def _list(x: object, size: int, what: str) -> list[Any]:
    if not isinstance(x, list) or len(x) != size:
        raise HandleError(f"{what}: expected a list of {size} entries, got {x!r}"[:200])
    return x


def _vec(x: object, size: int, what: str) -> list[float]:
    vals = _list(x, size, what)
    if not all(_is_number(v) for v in vals):
        raise HandleError(f"{what} must be {size} finite numbers, got {vals!r}"[:200])
    return [float(v) for v in vals]
