"""The triangle mesh value type shared by every part of igl-face.

A ``Mesh`` holds ``V : (n,3) float64`` and ``F : (m,3) int64``, both C-contiguous and read-only:
building a mesh copies the caller's arrays, so callers' arrays are never modified and a mesh never
changes after it is made. A mesh that is an instance of a morphable model (a fit result, a model
sample) carries that instance, which Face IK needs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from igl_face.errors import MeshError

if TYPE_CHECKING:
    from igl_face.fitting.model import ModelInstance


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True, order="C")
    a.setflags(write=False)
    return a


def validate_arrays(V: object, F: object, source: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Check and convert vertex and face arrays.

    Parameters
    ----------
    V : (n,3) array_like of real numbers
    F : (m,3) array_like of integers, each in ``[0, n)``
    source : what to name in errors (a file path or an argument name)

    Returns
    -------
    V : (n,3) float64, F : (m,3) int64, fresh C-contiguous copies.
    """
    try:
        Va = np.asarray(V, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{source}: vertices are not numeric: {exc}") from None
    if Va.ndim != 2 or Va.shape[1] != 3:
        raise MeshError(f"{source}: vertices must have shape (n,3), got {Va.shape}")
    if Va.shape[0] == 0:
        raise MeshError(f"{source}: the mesh has no vertices")
    bad = ~np.isfinite(Va).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{source}: {int(bad.sum())} vertices have non-finite coordinates "
            f"(first is vertex {int(np.flatnonzero(bad)[0])})"
        )
    Fa = np.asarray(F)
    if Fa.size == 0:
        raise MeshError(f"{source}: the mesh has no faces")
    if Fa.ndim != 2 or Fa.shape[1] != 3:
        raise MeshError(f"{source}: faces must be triangles of shape (m,3), got {Fa.shape}")
    integral = np.issubdtype(Fa.dtype, np.integer) or (
        np.issubdtype(Fa.dtype, np.floating) and np.isfinite(Fa).all() and (Fa == np.round(Fa)).all()
    )
    if not integral:
        raise MeshError(f"{source}: face indices must be integers")
    Fa = Fa.astype(np.int64)
    lo, hi = int(Fa.min()), int(Fa.max())
    if lo < 0 or hi >= Va.shape[0]:
        raise MeshError(
            f"{source}: face indices must lie in [0, {Va.shape[0]}), found range [{lo}, {hi}]"
        )
    return np.ascontiguousarray(Va), np.ascontiguousarray(Fa)


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: ``V (n,3) float64``, ``F (m,3) int64``, read-only.

    ``instance`` is set when the mesh is a morphable-model instance (model and coefficients).
    """

    V: np.ndarray
    F: np.ndarray
    instance: ModelInstance | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        V, F = validate_arrays(self.V, self.F)
        object.__setattr__(self, "V", _readonly(V))
        object.__setattr__(self, "F", _readonly(F))

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.F.shape[0])

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box: ``(min (3,), max (3,))``."""
        return self.V.min(axis=0), self.V.max(axis=0)

    @property
    def bbox_diagonal(self) -> float:
        """Length of the bounding-box diagonal (the scale for relative tolerances)."""
        lo, hi = self.bbox
        return float(np.linalg.norm(hi - lo))

    def with_vertices(self, V: np.ndarray, instance: ModelInstance | None = None) -> Mesh:
        """The same connectivity with new vertex positions ``V (n,3)``.

        The result carries ``instance`` when given (a deformer that solved coefficients, such as
        Face IK's ``prepared.instance()``), else this mesh's instance while ``V`` is still its shape;
        new positions that no set of coefficients was solved for are no model instance, so any
        other ``V`` drops it. Either instance must reproduce ``V`` (to 1e-9 of the diagonal).
        """
        mesh = Mesh(V, self.F)
        candidate = instance if instance is not None else self.instance
        if candidate is None:
            return mesh
        ok = np.abs(np.asarray(candidate.vertices) - mesh.V).max() <= 1e-9 * max(mesh.bbox_diagonal, 1e-300)
        if not ok:
            if instance is not None:
                raise MeshError("with_vertices: the given instance's shape is not V")
            return mesh
        return Mesh(mesh.V, mesh.F, instance=candidate)

    def __repr__(self) -> str:
        return f"Mesh(n_vertices={self.n_vertices}, n_faces={self.n_faces})"


def load_mesh(path: str | os.PathLike[str]) -> Mesh:
    """Read a triangle mesh from OBJ, OFF, PLY (ASCII or binary) or STL (ASCII or binary).

    The file is parsed in Python/numpy (never through a reader that can abort the process) and
    validated; a malformed file raises ``MeshError`` naming the file and the problem.
    """
    from igl_face.mesh import io as meshio

    V, F = meshio.read(os.fspath(path))
    return Mesh(*validate_arrays(V, F, source=os.fspath(path)))


def save_mesh(mesh: Mesh, path: str | os.PathLike[str]) -> None:
    """Write ``mesh`` to OBJ, OFF, PLY or STL (by extension), atomically."""
    from igl_face.mesh import io as meshio

    meshio.write(os.fspath(path), mesh.V, mesh.F)
