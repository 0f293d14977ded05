"""Mesh repair in one call, through MeshLab's filters (pymeshlab), keeping track of every vertex.

``clean_mesh`` merges duplicate vertices, removes duplicate and null faces, repairs non-manifold
edges and vertices, optionally closes holes up to a size and drops small components, and removes
unreferenced vertices. It reports what each step changed and returns ``vertex_map``, old index ->
new index (``-1`` for a removed vertex), so that handles and landmark indices survive the repair
(``carry_handles``). The original index rides through the filters as MeshLab's per-vertex quality,
which the filters copy along with the vertex (verified by the tests).

MeshLab: P. Cignoni et al., "MeshLab: an Open-Source Mesh Processing Tool", Eurographics Italian
Chapter Conference, 2008.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from igl_face.deform.handles import Handles
from igl_face.errors import HandleError, MeshError
from igl_face.mesh import Mesh
from igl_face.mesh.topology import edge_topology, mesh_info, non_manifold_vertices


@dataclass(frozen=True)
class CleanStep:
    """What one repair step changed."""

    name: str
    vertices_before: int
    vertices_after: int
    faces_before: int
    faces_after: int
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def changed(self) -> bool:
        return (self.vertices_before, self.faces_before) != (self.vertices_after, self.faces_after)


@dataclass(frozen=True, eq=False)
class CleanResult:
    """The repaired mesh, what each step did, and where each old vertex went.

    ``vertex_map : (n_old,) int64``: new index of each input vertex, ``-1`` where it was removed;
    merged vertices map to the same new vertex; a vertex split to repair non-manifoldness maps to
    the first of its copies. ``origin : (n_new,) int64``: the input vertex each new vertex comes from
    (the lowest index of those merged into it), to carry per-vertex data the other way.
    """

    mesh: Mesh
    vertex_map: np.ndarray
    steps: tuple[CleanStep, ...]
    before: dict[str, Any]
    after: dict[str, Any]
    origin: np.ndarray

    def report(self) -> dict[str, Any]:
        """A JSON-ready report: each step's counts and the mesh summary before and after."""
        return {
            "steps": [
                {"step": s.name, "vertices": [s.vertices_before, s.vertices_after],
                 "faces": [s.faces_before, s.faces_after], **s.detail}
                for s in self.steps
            ],
            "before": self.before,
            "after": self.after,
            "removed_vertices": int((self.vertex_map < 0).sum()),
        }


def merge_vertices(V: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """``(n,) int64``: for each vertex, the lowest index of the vertices it merges with.

    ``tolerance`` 0 merges exactly equal positions; otherwise vertices closer than ``tolerance``
    (absolute distance), and chains of them, merge.
    """
    V = np.asarray(V, dtype=np.float64)
    n = len(V)
    if tolerance > 0:
        pairs = cKDTree(V).query_pairs(tolerance, output_type="ndarray")
    else:
        P = np.ascontiguousarray(V + 0.0)  # -0.0 == 0.0
        bits = P.view(np.uint64)
        h = (bits[:, 0] * np.uint64(0x9E3779B97F4A7C15) ^ bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ bits[:, 2] * np.uint64(0x165667B19E3779F9))
        _, first, inv = np.unique(h, return_index=True, return_inverse=True)
        inv = inv.ravel()
        if not np.array_equal(P[first[inv]], P):  # a hash collision: sort the rows exactly
            _, inv = np.unique(P, axis=0, return_inverse=True)
            inv = inv.ravel()
        order = np.argsort(inv, kind="stable")
        same = inv[order][1:] == inv[order][:-1]
        pairs = np.stack([order[:-1][same], order[1:][same]], axis=1)
    if len(pairs) == 0:
        return np.arange(n, dtype=np.int64)
    A = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(A, directed=False)
    first = np.full(lab.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, lab, np.arange(n))
    return first[lab]


def clean_mesh(
    mesh: Mesh,
    *,
    merge_tolerance: float = 0.0,
    close_holes: int | None = None,
    min_component_faces: int | None = None,
    repair_non_manifold: bool = True,
    summarize: bool = True,
) -> CleanResult:
    """Repair ``mesh`` and say what changed.

    Parameters
    ----------
    mesh : the input (unchanged)
    merge_tolerance : vertices closer than this (absolute) are merged; 0 merges exact duplicates
    close_holes : close holes with at most this many boundary edges (``None``: leave holes)
    min_component_faces : remove connected components with fewer faces (``None``: keep all)
    repair_non_manifold : remove faces on non-manifold edges and split non-manifold vertices
    summarize : compute ``mesh_info`` before and after (``CleanResult.before``/``after``; else empty)

    Returns a ``CleanResult``; raises ``MeshError`` if nothing is left.
    """
    import pymeshlab

    if merge_tolerance < 0:
        raise MeshError(f"merge_tolerance must be >= 0, got {merge_tolerance}")
    if close_holes is not None and close_holes < 3:
        raise MeshError(f"close_holes must be at least 3 edges, got {close_holes}")
    if min_component_faces is not None and min_component_faces < 1:
        raise MeshError(f"min_component_faces must be at least 1, got {min_component_faces}")
    before = mesh_info(mesh) if summarize else {}
    n0, m0 = mesh.n_vertices, mesh.n_faces
    steps: list[CleanStep] = []

    rep = merge_vertices(mesh.V, merge_tolerance)
    keep = np.flatnonzero(rep == np.arange(n0))
    compact = np.full(n0, -1, np.int64)
    compact[keep] = np.arange(len(keep))
    V1 = mesh.V[keep]
    F1 = compact[rep[mesh.F]]
    steps.append(CleanStep("merge_vertices", n0, len(V1), m0, len(F1),
                           {"merged": int(n0 - len(V1)), "tolerance": merge_tolerance}))

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V1, F1.astype(np.int32), v_scalar_array=np.arange(len(V1), dtype=np.float64)))

    def run(name: str, filt: str, **kw: Any) -> None:
        cm = ms.current_mesh()
        nv, nf = cm.vertex_number(), cm.face_number()
        with contextlib.redirect_stdout(io.StringIO()):
            out = getattr(ms, filt)(**kw)
        cm = ms.current_mesh()
        detail = {k: v for k, v in (out or {}).items() if isinstance(v, (int, float))}
        steps.append(CleanStep(name, nv, cm.vertex_number(), nf, cm.face_number(), detail))

    def skip(name: str) -> None:
        cm = ms.current_mesh()
        nv, nf = cm.vertex_number(), cm.face_number()
        steps.append(CleanStep(name, nv, nv, nf, nf, {"found": 0}))

    try:
        run("remove_duplicate_faces", "meshing_remove_duplicate_faces")
        run("remove_null_faces", "meshing_remove_null_faces")
        if repair_non_manifold:  # MeshLab's repairs cost a topology pass each: run them only when needed
            Fn = _faces(ms)
            topo = edge_topology(Fn)
            if (topo[1] > 2).any():
                run("repair_non_manifold_edges", "meshing_repair_non_manifold_edges", method="Remove Faces")
                Fn = _faces(ms)
                topo = edge_topology(Fn)
            else:
                skip("repair_non_manifold_edges")
            if len(non_manifold_vertices(Fn, ms.current_mesh().vertex_number(), topo)):
                run("repair_non_manifold_vertices", "meshing_repair_non_manifold_vertices", vertdispratio=0.0)
            else:
                skip("repair_non_manifold_vertices")
        if close_holes is not None:
            run("close_holes", "meshing_close_holes", maxholesize=int(close_holes), refinehole=False,
                selfintersection=False)
        if min_component_faces is not None:
            run("remove_small_components", "meshing_remove_connected_component_by_face_number",
                mincomponentsize=int(min_component_faces), removeunref=False)
        run("remove_unreferenced_vertices", "meshing_remove_unreferenced_vertices")
    except pymeshlab.PyMeshLabException as exc:
        raise MeshError(f"mesh repair failed: {exc}") from None

    cm = ms.current_mesh()
    V2 = np.array(cm.vertex_matrix(), dtype=np.float64)
    F2 = np.array(cm.face_matrix(), dtype=np.int64)
    if len(V2) == 0 or len(F2) == 0:
        raise MeshError("nothing is left of the mesh after repair")
    origin = np.rint(cm.vertex_scalar_array()).astype(np.int64)
    if not (origin.min() >= 0 and origin.max() < len(V1) and np.array_equal(V2, V1[origin])):
        raise MeshError("mesh repair lost track of the vertex indices")  # pymeshlab broke its contract
    new_of_mid = np.full(len(V1), -1, np.int64)
    order = np.argsort(origin, kind="stable")[::-1]  # the first copy wins
    new_of_mid[origin[order]] = order
    vertex_map = new_of_mid[compact[rep]]
    vertex_map.setflags(write=False)
    old_of_new = keep[origin]
    old_of_new.setflags(write=False)
    clean = Mesh(V2, F2)
    after = mesh_info(clean) if summarize else {}
    return CleanResult(clean, vertex_map, tuple(steps), before, after, old_of_new)


def _faces(ms: Any) -> np.ndarray:
    return np.asarray(ms.current_mesh().face_matrix(), dtype=np.int64)


def carry_handles(handles: Handles, vertex_map: np.ndarray, *, merge: str = "error") -> Handles:
    """The same handles on a repaired or simplified mesh, through ``vertex_map`` (old -> new, -1 removed).

    ``merge`` says what to do when vertex handles land on the same new vertex: ``"error"`` raises
    ``HandleError``; ``"first"`` keeps the first of them (its target, weight and group).
    Surface-point handles keep their barycentric weights over the mapped vertices.
    """
    vm = np.asarray(vertex_map)
    idx = handles.vertex_ids
    if idx.size and idx.max() >= len(vm):
        raise HandleError(f"handles reach vertex {int(idx.max())}, the vertex map has {len(vm)} entries")
    new = vm[idx]
    lost = np.flatnonzero(((new < 0) & (handles.bary > 0)).any(axis=1))
    if lost.size:
        raise HandleError(
            f"{lost.size} handles sit on removed vertices (first: handle {int(lost[0])} on vertex "
            f"{int(idx[lost[0], 0])})"
        )
    new = np.where(new < 0, new.max(axis=1, keepdims=True), new)
    keep = np.arange(handles.k)
    vert = handles.is_vertex
    if vert.any():
        _, first, counts = np.unique(new[vert, 0], return_index=True, return_counts=True)
        if (counts > 1).any():
            if merge != "first":
                raise HandleError(
                    f"{int((counts > 1).sum())} new vertices carry several handles; pass merge='first' "
                    "to keep one"
                )
            vidx = np.flatnonzero(vert)
            keep = np.sort(np.concatenate([vidx[first], np.flatnonzero(~vert)]))
    w = None if handles.weights is None else handles.weights[keep]
    return Handles(new[keep], handles.bary[keep], handles.targets[keep], w, handles.groups[keep])
