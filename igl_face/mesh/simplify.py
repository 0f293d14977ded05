"""Mesh decimation by quadric edge collapse (fast-simplification), with the fine -> coarse vertex map.

``simplify_mesh`` collapses edges in order of quadric error (Garland and Heckbert, "Surface
simplification using quadric error metrics", SIGGRAPH 1997) through fast-simplification's port of
Sven Forstmann's Fast-Quadric-Mesh-Simplification, records the collapses and replays them to learn
which coarse vertex each fine vertex went to, so that data on the fine mesh (handles, landmarks,
labels) can be carried to the coarse one (``igl_face.mesh.cleanup.carry_handles`` with ``merge="first"``).
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass

import numpy as np

from igl_face.errors import MeshError
from igl_face.mesh import Mesh


@dataclass(frozen=True, eq=False)
class SimplifyResult:
    """The coarse mesh and ``vertex_map : (n_fine,) int64``, the coarse vertex of each fine vertex."""

    mesh: Mesh
    vertex_map: np.ndarray
    collapses: int

    def report(self) -> dict[str, int]:
        return {"vertices": self.mesh.n_vertices, "faces": self.mesh.n_faces, "collapses": self.collapses}


def simplify_mesh(
    mesh: Mesh,
    *,
    target_faces: int | None = None,
    ratio: float | None = None,
    aggressiveness: float = 7.0,
    preserve_border: bool = False,
) -> SimplifyResult:
    """Decimate ``mesh`` to about ``target_faces`` faces, or to ``ratio`` of its faces.

    Parameters
    ----------
    mesh : the fine mesh (unchanged)
    target_faces : the number of faces to aim for (give this or ``ratio``)
    ratio : the fraction of faces to keep, in ``(0, 1]``
    aggressiveness : fast-simplification's ``agg``: higher is faster, lower keeps the shape better
    preserve_border : never collapse an edge touching an open border

    Returns a ``SimplifyResult``; every fine vertex maps to a coarse vertex.
    """
    import fast_simplification

    if (target_faces is None) == (ratio is None):
        raise MeshError("give exactly one of target_faces and ratio")
    m = mesh.n_faces
    if ratio is not None:
        if not 0 < ratio <= 1:
            raise MeshError(f"ratio must lie in (0, 1], got {ratio}")
        target = max(round(ratio * m), 1)
    else:
        if int(target_faces) < 1:  # type: ignore[arg-type]
            raise MeshError(f"target_faces must be at least 1, got {target_faces}")
        target = int(target_faces)  # type: ignore[arg-type]
    if target >= m:
        return SimplifyResult(mesh, np.arange(mesh.n_vertices, dtype=np.int64), 0)
    V = np.array(mesh.V, dtype=np.float64)
    F = np.array(mesh.F, dtype=np.int64)
    with contextlib.redirect_stdout(io.StringIO()):
        Vs, Fs, collapses = fast_simplification.simplify(
            V, F, target_count=target, agg=float(aggressiveness), return_collapses=True,
            preserve_border=preserve_border,
        )
        Vc, Fc, mapping = fast_simplification.replay_simplification(V, F, collapses)
    Fc = np.asarray(Fc, dtype=np.int64).reshape(-1, 3)
    Fs = np.asarray(Fs, dtype=np.int64).reshape(-1, 3)
    if Fs.shape == Fc.shape and len(Vs) == len(Vc) and np.array_equal(Fs, Fc):
        Vc = Vs  # the same mesh; the replay computes positions in float32, the simplification in float64
    Vc = np.asarray(Vc, dtype=np.float64)
    mapping = np.asarray(mapping, dtype=np.int64)
    if len(Fc) == 0:
        raise MeshError(f"simplification to {target} faces left no faces")
    if mapping.shape != (mesh.n_vertices,) or mapping.min() < 0 or mapping.max() >= len(Vc):
        raise MeshError("simplification returned an inconsistent vertex map")
    mapping.setflags(write=False)
    return SimplifyResult(Mesh(Vc, Fc), mapping, len(collapses))
