"""What a triangle mesh is made of: counts, bounding box, manifoldness, holes, components.

Computed with numpy and scipy on the face array alone, so that it works on any mesh, however broken
(libigl's manifoldness helpers assume what they test). Edges are undirected vertex pairs; an edge with
one face is a boundary edge, with more than two it is non-manifold. A vertex is non-manifold when its
faces form more than one fan (joined through edges at that vertex). Holes are the boundary loops.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from igl_face.errors import MeshError
from igl_face.mesh import Mesh


def edge_topology(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges and their face counts.

    Parameters
    ----------
    F : (m,3) int64

    Returns
    -------
    E : (e,2) int64 unique edges, ``E[:,0] < E[:,1]``
    count : (e,) int64 number of faces on each edge
    he_edge : (m,3) int64 the edge of each face's half-edge ``(F[:,c], F[:,(c+1)%3])``
    """
    a, b = F.ravel(), np.roll(F, -1, axis=1).ravel()
    lo, hi = np.minimum(a, b).astype(np.int64), np.maximum(a, b).astype(np.int64)
    base = int(hi.max()) + 1 if len(hi) else 1
    keys, inv, count = np.unique(lo * base + hi, return_inverse=True, return_counts=True)
    E = np.stack([keys // base, keys % base], axis=1)
    return E, count, inv.reshape(F.shape)


Topology = tuple[np.ndarray, np.ndarray, np.ndarray]


def boundary_loops(F: np.ndarray, n_vertices: int, topo: Topology | None = None) -> list[np.ndarray]:
    """The vertices of each boundary loop (a hole or an outer border), as ``(len,) int64`` arrays.

    Loops are the connected components of the boundary-edge graph, each listed in sorted order.
    ``topo`` is ``edge_topology(F)`` when already computed.
    """
    E, count, _ = topo or edge_topology(F)
    B = E[count == 1]
    if len(B) == 0:
        return []
    A = sp.coo_matrix((np.ones(len(B)), (B[:, 0], B[:, 1])), shape=(n_vertices, n_vertices))
    _, lab = connected_components(A, directed=False)
    verts = np.unique(B)
    groups = lab[verts]
    order = np.argsort(groups, kind="stable")
    splits = np.flatnonzero(np.diff(groups[order])) + 1
    return np.split(verts[order], splits)


def face_components(F: np.ndarray, topo: Topology | None = None) -> np.ndarray:
    """``(m,) int64``: the connected component of each face, faces joined through shared edges."""
    m = len(F)
    _, _, he_edge = topo or edge_topology(F)
    e = he_edge.ravel()
    f = np.repeat(np.arange(m), 3)
    order = np.argsort(e, kind="stable")
    e, f = e[order], f[order]
    same = e[1:] == e[:-1]
    A = sp.coo_matrix((np.ones(int(same.sum())), (f[:-1][same], f[1:][same])), shape=(m, m))
    return connected_components(A, directed=False)[1].astype(np.int64)


def non_manifold_vertices(F: np.ndarray, n_vertices: int, topo: Topology | None = None) -> np.ndarray:
    """``(k,) int64``: vertices whose incident faces form more than one edge-connected fan."""
    m = len(F)
    he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    corner_a = np.arange(3 * m)  # corner of he[:,0] is (f, c); of he[:,1] is (f, c+1)
    corner_b = (corner_a // 3) * 3 + (corner_a % 3 + 1) % 3
    swap = he[:, 0] > he[:, 1]
    lo_corner = np.where(swap, corner_b, corner_a)
    hi_corner = np.where(swap, corner_a, corner_b)
    _, _, he_edge = topo or edge_topology(F)
    key = he_edge.ravel()
    order = np.argsort(key, kind="stable")
    key, lo_corner, hi_corner = key[order], lo_corner[order], hi_corner[order]
    same = key[1:] == key[:-1]
    rows = np.concatenate([lo_corner[:-1][same], hi_corner[:-1][same]])
    cols = np.concatenate([lo_corner[1:][same], hi_corner[1:][same]])
    A = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * m))
    _, lab = connected_components(A, directed=False)
    pairs = np.unique(F.ravel().astype(np.int64) * (3 * m) + lab)
    fans = np.bincount(pairs // (3 * m), minlength=n_vertices)
    return np.flatnonzero(fans > 1).astype(np.int64)


def mesh_info(mesh: Mesh) -> dict[str, Any]:
    """A JSON-ready summary of ``mesh``.

    Keys: ``n_vertices``, ``n_faces``, ``n_edges``, ``bbox_min``, ``bbox_max``, ``bbox_diagonal``,
    ``boundary_edges``, ``non_manifold_edges``, ``edge_manifold``, ``non_manifold_vertices``,
    ``vertex_manifold``, ``manifold``, ``boundary_loops`` (holes and borders), ``boundary_loop_sizes``,
    ``components``, ``component_faces`` (largest first), ``unreferenced_vertices``, ``duplicate_faces``,
    ``degenerate_faces`` (a repeated vertex; left out of the edge, loop and component counts),
    ``zero_area_faces``, ``closed``, ``euler_characteristic``,
    ``genus`` (for a closed manifold with one component, else ``None``).
    """
    if not isinstance(mesh, Mesh):
        raise MeshError(f"mesh_info: mesh must be an igl_face.Mesh, got {type(mesh).__name__}")
    V, F = mesh.V, mesh.F
    n, m = len(V), len(F)
    is_degenerate = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    Ft = F[~is_degenerate]  # a face with a repeated vertex has no proper edges: leave it out of topology
    topo = edge_topology(Ft)
    E, count, _ = topo
    loops = boundary_loops(Ft, n, topo) if len(Ft) else []
    comp = face_components(Ft, topo) if len(Ft) else np.zeros(0, np.int64)
    comp_sizes = np.sort(np.bincount(comp))[::-1]
    nmv = non_manifold_vertices(Ft, n, topo) if len(Ft) else np.zeros(0, np.int64)
    used = np.zeros(n, bool)
    used[F.ravel()] = True
    S = np.sort(F, axis=1)
    S = S[np.lexsort((S[:, 2], S[:, 1], S[:, 0]))]
    dup = int((S[1:] == S[:-1]).all(axis=1).sum())
    degenerate = int(is_degenerate.sum())
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    n_used = int(used.sum())
    chi = n_used - len(E) + len(Ft)
    nm_edges = int((count > 2).sum())
    closed = not loops
    manifold = nm_edges == 0 and len(nmv) == 0
    genus = (2 - chi) // 2 if closed and manifold and len(comp_sizes) == 1 else None
    lo, hi = mesh.bbox
    return {
        "n_vertices": n,
        "n_faces": m,
        "n_edges": len(E),
        "bbox_min": lo.tolist(),
        "bbox_max": hi.tolist(),
        "bbox_diagonal": mesh.bbox_diagonal,
        "boundary_edges": int((count == 1).sum()),
        "non_manifold_edges": nm_edges,
        "edge_manifold": nm_edges == 0,
        "non_manifold_vertices": len(nmv),
        "vertex_manifold": len(nmv) == 0,
        "manifold": manifold,
        "boundary_loops": len(loops),
        "boundary_loop_sizes": sorted((len(x) for x in loops), reverse=True),
        "components": len(comp_sizes),
        "component_faces": comp_sizes.tolist(),
        "unreferenced_vertices": n - n_used,
        "duplicate_faces": int(dup),
        "degenerate_faces": degenerate,
        "zero_area_faces": int((area2 <= 1e-14 * max(mesh.bbox_diagonal, 1e-300) ** 2).sum()),
        "closed": closed,
        "euler_characteristic": int(chi),
        "genus": None if genus is None else int(genus),
    }
