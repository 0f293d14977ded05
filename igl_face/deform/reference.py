"""Regression references across deformation methods: store results, re-run, say what moved.

A reference is one JSON file for one case (a mesh and its handles) and several methods or
variants. For each it keeps the variant's parameters as given and every parameter as run, the
status (ok, approximate, failed, skipped and why), the metrics, and the result's vertices in
float32, relative to the rest mesh's bounding box and scaled by its diagonal (so their storage
error is about 1e-7 of the diagonal whatever the mesh's position), zlib-compressed and base64
encoded: enough to measure how far a new result is from the stored one, vertex by vertex (a hash
cannot give a distance, and moments miss one vertex moved by 1e-5 of the diagonal). It also keeps
the library versions that produced it (numpy, scipy, libigl, igl-face, Python)::

    {"format": "igl-face-compare-reference", "version": 1, "case": ..., "tolerance": 1e-6,
     "versions": {...}, "mesh": {"n_vertices", "n_faces", "bbox_min", "bbox_max", "bbox_diagonal"},
     "methods": {LABEL: {"method", "variant_params", "params", "status", "reason", "metrics",
                         "vertices": {"encoding", "dtype", "shape", "data"}}}}

``write_reference(report, path)`` writes one from a ``ComparisonReport``; ``check_reference(mesh,
handles, reference)`` re-runs the reference's methods with the variants' parameters (today's
defaults for the rest) and returns one ``Deviation`` per method: the largest vertex distance
relative to the diagonal, failed beyond the tolerance, and any change of status.
"""

from __future__ import annotations

import base64
import json
import math
import os
import platform
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.deform.compare import ComparisonReport, MethodSpec, compare, params_text, parse_method
from igl_face.deform.handles import Handles
from igl_face.errors import IglFaceError
from igl_face.files import read_document, refuse_overwrite, write_text
from igl_face.jsonable import jsonable
from igl_face.mesh import Mesh

REFERENCE_FORMAT = "igl-face-compare-reference"
REFERENCE_VERSION = 1
DEFAULT_TOLERANCE = 1e-6
"""Largest allowed distance of a vertex from its reference, relative to the bounding-box diagonal
(ten times the float32 storage error; far below a visible change)."""

ENCODING = "base64(zlib(float32 little-endian, C order, (V - rest bbox min) / rest bbox diagonal))"


def library_versions() -> dict[str, str]:
    """The versions of the libraries a result depends on (``"absent"`` where not installed)."""
    out = {"python": platform.python_version()}
    for dist in ("igl-face", "libigl", "numpy", "scipy", "numba", "cholespy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "absent"
    return out


def encode_vertices(V: np.ndarray, V0: np.ndarray) -> dict[str, Any]:
    """``V (n,3)`` as the reference's compressed float32 text, relative to rest vertices ``V0``."""
    lo = V0.min(axis=0)
    diag = float(np.linalg.norm(V0.max(axis=0) - lo)) or 1.0
    rel = np.ascontiguousarray(((np.asarray(V, np.float64) - lo) / diag).astype("<f4"))
    return {"encoding": ENCODING, "dtype": "float32", "shape": list(rel.shape),
            "data": base64.b64encode(zlib.compress(rel.tobytes(), 9)).decode("ascii")}


def decode_vertices(entry: Mapping[str, Any], V0: np.ndarray, where: str = "reference") -> np.ndarray:
    """The ``(n,3) float64`` vertices of an ``encode_vertices`` entry, for rest vertices ``V0``."""
    try:
        if entry["encoding"] != ENCODING:
            raise ValueError(f"unknown encoding {entry['encoding']!r}")
        shape = tuple(int(x) for x in entry["shape"])
        raw = zlib.decompress(base64.b64decode(entry["data"], validate=True))
        rel = np.frombuffer(raw, dtype="<f4").reshape(shape)
    except (KeyError, TypeError, ValueError, zlib.error) as exc:
        raise IglFaceError(f"{where}: vertices cannot be read ({exc})") from None
    lo = V0.min(axis=0)
    diag = float(np.linalg.norm(V0.max(axis=0) - lo)) or 1.0
    return rel.astype(np.float64) * diag + lo


SKETCH_ROWS = 64
SKETCH_ENCODING = ("sketch: (k,3) float64 = G ((V - rest bbox min) / rest bbox diagonal) / sqrt(k), "
                   "G[i,j] = +-1 from splitmix64(i * n + j)")


def _signs(k: int, n: int) -> np.ndarray:
    """``(k,n)`` +-1, the same on every machine: the top bit of splitmix64 of each entry's index."""
    z = np.arange(k * n, dtype=np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return np.where(z >> np.uint64(63), 1.0, -1.0).reshape(k, n)


def sketch_vertices(V: np.ndarray, V0: np.ndarray, k: int = SKETCH_ROWS) -> np.ndarray:
    """A ``(k,3)`` random projection of ``V (n,3)`` (relative to the rest box of ``V0``).

    The distance of two sketches estimates the distance of the two vertex sets over all vertices,
    ``|V - W|_F / diagonal`` (Johnson-Lindenstrauss: within about 20% for k = 64), and one vertex
    moved by ``d`` shows as about ``d``; the sketch does not give the vertices back, so references
    of meshes whose licence forbids copying them (the shared data) can be kept in a repository.
    """
    lo = V0.min(axis=0)
    diag = float(np.linalg.norm(V0.max(axis=0) - lo)) or 1.0
    rel = (np.asarray(V, np.float64) - lo) / diag
    return _signs(k, len(rel)) @ rel / math.sqrt(k)


def make_reference(report: ComparisonReport, tolerance: float = DEFAULT_TOLERANCE,
                   store: str = "vertices") -> dict[str, Any]:
    """The reference document of ``report`` (see the module docstring).

    ``store="vertices"`` keeps each result's float32 vertices (a distance per vertex);
    ``"sketch"`` keeps only a random projection of them (``sketch_vertices``: a distance over all
    vertices, and nothing that gives the mesh back), for meshes that must not be copied.
    """
    if store not in ("vertices", "sketch"):
        raise IglFaceError(f"store must be 'vertices' or 'sketch', got {store!r}")
    _check_tolerance(tolerance)
    mesh = report.mesh
    lo, hi = mesh.bbox
    methods: dict[str, Any] = {}
    for label, spec in report.methods.items():
        entry: dict[str, Any] = {"method": spec.name, "variant_params": jsonable(dict(spec.params))}
        if label in report.results:
            r = report.results[label]
            entry.update({"params": jsonable(r.params), "status": r.status, "reason": r.failure or None,
                          "metrics": {k: v for k, v in jsonable(r.metrics).items()
                                      if not k.endswith("_seconds")},
                          **({"vertices": encode_vertices(r.V, mesh.V)} if store == "vertices" else
                             {"sketch": {"encoding": SKETCH_ENCODING,
                                         "data": sketch_vertices(r.V, mesh.V).tolist()}})})
        elif label in report.failed:
            entry.update({"status": "failed", "reason": report.failed[label]})
        else:
            entry.update({"status": "skipped", "reason": report.skipped.get(label, "")})
        methods[label] = entry
    return {
        "format": REFERENCE_FORMAT, "version": REFERENCE_VERSION, "case": report.case,
        "tolerance": tolerance, "versions": library_versions(),
        "mesh": {"n_vertices": mesh.n_vertices, "n_faces": mesh.n_faces, "bbox_min": lo.tolist(),
                 "bbox_max": hi.tolist(), "bbox_diagonal": mesh.bbox_diagonal},
        "handles": {"count": report.handles.k},
        "methods": methods,
    }


def write_reference(report: ComparisonReport, path: str | os.PathLike[str], *,
                    tolerance: float = DEFAULT_TOLERANCE,
                    inputs: Sequence[str | os.PathLike[str] | None] = (), store: str = "vertices") -> Path:
    """Write the reference of ``report`` to ``path`` (atomically; never over one of ``inputs``);
    ``store`` as in ``make_reference``."""
    p = Path(path).expanduser()
    refuse_overwrite(p, *inputs)
    if not p.parent.is_dir():
        raise IglFaceError(f"reference {os.fspath(path)!r}: folder {os.fspath(p.parent)!r} does not exist")
    write_text(p, json.dumps(make_reference(report, tolerance, store), indent=1, allow_nan=False) + "\n")
    return p


def load_reference(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check a reference file (format, version, methods); ``IglFaceError`` if it is not one."""
    where = f"reference {os.fspath(path)!r}"
    doc = read_document(path, REFERENCE_FORMAT, (REFERENCE_VERSION,), "an igl-face compare reference")
    methods = doc.get("methods")
    mesh = doc.get("mesh")
    if not isinstance(methods, dict) or not isinstance(mesh, dict):
        raise IglFaceError(f"{where}: 'methods' and 'mesh' must be objects")
    for label, e in methods.items():
        if not isinstance(e, dict) or not isinstance(e.get("method"), str) or \
                not isinstance(e.get("variant_params", {}), dict) or e.get("status") not in \
                ("ok", "approximate", "failed", "skipped"):
            raise IglFaceError(f"{where}: method {label!r}: needs 'method', 'variant_params' and a status")
    tol = doc.get("tolerance", DEFAULT_TOLERANCE)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0):
        raise IglFaceError(f"{where}: tolerance must be a positive number, got {tol!r}")
    doc["_path"] = os.fspath(path)
    return doc


def reference_methods(ref: Mapping[str, Any]) -> list[MethodSpec]:
    """The methods and variants of a reference, with the parameters the variants were given."""
    return [MethodSpec(label, e["method"], dict(e.get("variant_params", {})))
            for label, e in ref["methods"].items()]


@dataclass(frozen=True)
class Deviation:
    """How far one method's result is from its reference.

    ``distance``: the largest vertex distance over the bounding-box diagonal (``None`` when one
    of the two has no result); ``vertex``: where it is largest; ``failed``: beyond ``tolerance``,
    or the status changed, or there is no reference for the method.
    """

    label: str
    distance: float | None
    tolerance: float
    vertex: int | None
    failed: bool
    message: str

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "distance": self.distance, "tolerance": self.tolerance,
                "vertex": self.vertex, "failed": self.failed, "message": self.message}


def _check_tolerance(tol: float) -> None:
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0):
        raise IglFaceError(f"tolerance must be a positive number (relative to the diagonal), got {tol!r}")


def check_mesh(ref: Mapping[str, Any], mesh: Mesh) -> None:
    """Raise ``IglFaceError`` unless ``mesh`` is the rest mesh the reference was written for."""
    m = ref["mesh"]
    where = f"reference {ref.get('_path', '')!r}".replace(" ''", "")
    if m.get("n_vertices") != mesh.n_vertices or m.get("n_faces") != mesh.n_faces:
        raise IglFaceError(f"{where} was written for a mesh of {m.get('n_vertices')} vertices and "
                           f"{m.get('n_faces')} faces; this one has {mesh.n_vertices} and {mesh.n_faces}")
    lo, hi = mesh.bbox
    try:
        off = max(np.abs(np.asarray(m["bbox_min"], float) - lo).max(),
                  np.abs(np.asarray(m["bbox_max"], float) - hi).max())
    except (KeyError, TypeError, ValueError):
        raise IglFaceError(f"{where}: 'mesh' needs bbox_min and bbox_max") from None
    if not off <= 1e-6 * max(mesh.bbox_diagonal, 1e-300):
        raise IglFaceError(f"{where} was written for another rest mesh (its bounding box differs by "
                           f"{off:.3g})")


def compare_to_reference(report: ComparisonReport, ref: Mapping[str, Any],
                         tolerance: float | None = None) -> list[Deviation]:
    """One ``Deviation`` per method of ``report`` (and of ``ref`` missing from it)."""
    tol = float(ref.get("tolerance", DEFAULT_TOLERANCE) if tolerance is None else tolerance)
    _check_tolerance(tol)
    check_mesh(ref, report.mesh)
    diag = report.mesh.bbox_diagonal or 1.0
    out = []
    entries = ref["methods"]
    for label in report.methods:
        e = entries.get(label)
        now = (report.results[label].status if label in report.results
               else "failed" if label in report.failed else "skipped")
        if e is None:
            out.append(Deviation(label, None, tol, None, True, f"{label}: no reference for this method"))
            continue
        was = e["status"]
        if label in report.results and "vertices" in e:
            W = decode_vertices(e["vertices"], report.mesh.V, f"reference, method {label!r}")
            V = report.results[label].V
            if W.shape != V.shape:
                out.append(Deviation(label, None, tol, None, True,
                                     f"{label}: {len(V)} vertices, the reference has {len(W)}"))
                continue
            d = np.linalg.norm(V - W, axis=1) / diag
            i = int(np.argmax(d))
            dist = float(d[i])
            moved = not dist <= tol
            changed = was != now
            msg = (f"{label}: moved by {dist:.3g} of the diagonal at vertex {i} (tolerance {tol:g})"
                   if moved else f"{label}: within tolerance ({dist:.3g} <= {tol:g} of the diagonal)")
            if changed:
                msg += f"; status {was} -> {now}"
            out.append(Deviation(label, dist, tol, i, moved or changed, msg))
            continue
        if label in report.results and "sketch" in e:
            out.append(_sketch_deviation(label, e, report, was, now, tol))
            continue
        if was == now:
            out.append(Deviation(label, None, tol, None, False, f"{label}: still {now}"))
            continue
        why = report.skipped.get(label) or report.failed.get(label) or ""
        out.append(Deviation(label, None, tol, None, True,
                             f"{label}: was {was}, now {now}" + (f" ({why})" if why else "")))
    return out


def _sketch_deviation(label: str, e: Mapping[str, Any], report: ComparisonReport, was: str, now: str,
                      tol: float) -> Deviation:
    try:
        if e["sketch"]["encoding"] != SKETCH_ENCODING:
            raise ValueError(f"unknown encoding {e['sketch']['encoding']!r}")
        S = np.asarray(e["sketch"]["data"], np.float64)
        if S.ndim != 2 or S.shape[1] != 3:
            raise ValueError(f"shape {S.shape}")
    except (KeyError, TypeError, ValueError) as exc:
        raise IglFaceError(f"reference, method {label!r}: sketch cannot be read ({exc})") from None
    dist = float(np.linalg.norm(sketch_vertices(report.results[label].V, report.mesh.V, len(S)) - S))
    moved = not dist <= tol
    msg = (f"{label}: moved by about {dist:.3g} of the diagonal over all vertices (sketched; "
           f"tolerance {tol:g})" if moved else
           f"{label}: within tolerance (about {dist:.3g} <= {tol:g} of the diagonal, sketched)")
    if was != now:
        msg += f"; status {was} -> {now}"
    return Deviation(label, dist, tol, None, moved or was != now, msg)


def check_reference(mesh: Mesh, handles: Handles, reference: str | os.PathLike[str] | Mapping[str, Any], *,
                    methods: Sequence[str | MethodSpec] | None = None, tolerance: float | None = None,
                    case: str = "") -> tuple[ComparisonReport, list[Deviation]]:
    """Re-run a reference's methods (or the named ones, which it must hold) and compare.

    Returns the new report and one ``Deviation`` per method; ``IglFaceError`` when the reference
    cannot be read or was written for another mesh.
    """
    ref = load_reference(reference) if isinstance(reference, (str, os.PathLike)) else reference
    check_mesh(ref, mesh)
    specs = reference_methods(ref)
    if methods is not None:
        by_label = {s.label: s for s in specs}
        specs = [m if isinstance(m, MethodSpec) else by_label.get(str(m).strip()) or parse_method(str(m))
                 for m in methods]
    report = compare(mesh, handles, methods=specs, case=case or str(ref.get("case", "")), timing=False)
    return report, compare_to_reference(report, ref, tolerance)


def describe_variant(entry: Mapping[str, Any]) -> str:
    """``method k=v ...`` of a reference entry."""
    return f"{entry['method']} {params_text(entry.get('params', entry.get('variant_params', {})))}"
