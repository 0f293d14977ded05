"""An example third-party igl-face plugin: radial basis function space deformation.

Botsch and Kobbelt, "Real-Time Shape Editing using Radial Basis Functions", Eurographics 2005: the
handle displacements are interpolated over space by a polyharmonic spline with a linear polynomial,
``f(x) = sum_j w_j phi(|x - c_j|) + A x + b``, and every vertex moves by ``f``. Handles are met
exactly; surface-point handles are constrained through the barycentric combination of their vertices.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from igl_face.deform import Deformer, PreparedDeformation
from igl_face.deform.handles import Handles
from igl_face.errors import DeformError, HandleError
from igl_face.mesh import Mesh
from igl_face.plugin import Param

KERNELS = {"cubic": lambda r: r**3, "linear": lambda r: r}


class _PreparedRBF(PreparedDeformation):
    def __init__(self, mesh: Mesh, handles: Handles, basis: np.ndarray, inverse: np.ndarray) -> None:
        self.mesh, self.handles = mesh, handles
        self._basis = basis  # (n, k+4): kernel values at the vertices, then x, y, z, 1
        self._inverse = inverse  # (k+4, k+4) pseudo-inverse of the interpolation system
        self._rest = handles.points(mesh.V)

    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        t = self.handles.check_targets(targets)
        rhs = np.zeros((self._inverse.shape[0], 3))
        rhs[: self.handles.k] = t - self._rest
        return np.asarray(self.mesh.V) + self._basis @ (self._inverse @ rhs)


class RadialBasis(Deformer):
    """Radial basis function space deformation (Botsch and Kobbelt 2005)."""

    name: ClassVar[str] = "rbf"
    capabilities: ClassVar[frozenset[str]] = frozenset({"surface_handles", "rigid_invariant"})
    schema: ClassVar[dict[str, Param]] = {
        "kernel": Param(str, "radial kernel: |r|^3 (cubic) or |r| (linear)", choices=("cubic", "linear")),
    }

    def __init__(self, *, kernel: str = "cubic") -> None:
        self.kernel = kernel

    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedDeformation:
        if not isinstance(mesh, Mesh):
            raise DeformError(f"rbf: expected a Mesh, got {type(mesh).__name__}")
        if not isinstance(handles, Handles):
            raise HandleError(f"rbf: expected Handles, got {type(handles).__name__}")
        if self.kernel not in KERNELS:
            raise DeformError(f"rbf: unknown kernel {self.kernel!r}; kernels are {', '.join(KERNELS)}")
        handles.check(mesh.n_vertices, "rbf handles")
        phi = KERNELS[self.kernel]
        V = np.asarray(mesh.V)
        centres = handles.points(V)
        r = np.linalg.norm(V[:, None, :] - centres[None, :, :], axis=2)
        basis = np.hstack([phi(r), V, np.ones((len(V), 1))])
        C = handles.constraint_matrix(mesh.n_vertices)
        top = C @ basis  # each handle's point is the barycentric combination of its vertices
        P = np.hstack([centres, np.ones((handles.k, 1))])
        system = np.block([[top], [P.T, np.zeros((4, 4))]])
        return _PreparedRBF(mesh, handles, basis, np.linalg.pinv(system, rcond=1e-12))
