"""k-harmonic deformation (Botsch & Sorkine 2008; libigl tutorials 401 and 402), as a plugin.

The handles' displacements are interpolated by the k-harmonic field that minimises
``1/2 tr(D^T Q D)`` with ``Q = -L (M^-1 (-L))^(k-1)``, ``L`` the cotangent Laplacian and ``M`` the
Voronoi mass matrix: libigl's ``harmonic(V, F, b, bc, k)`` discretisation, so that with vertex
handles the result is ``V + igl.harmonic(V, F, b, T - V[b], k)``. The problem is linear:
``prepare`` factorises the reduced system once; ``solve`` is one back-substitution for the three
coordinates, or, when every handle group moves affinely (a rigid drag of the rest points), one dense
product with precomputed responses (``igl_face.deform.quadratic``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from igl_face.deform import Deformer, PreparedDeformation, check_inputs
from igl_face.deform.handles import Handles
from igl_face.deform.laplacian import cotangent_operators, kharmonic_operator
from igl_face.deform.quadratic import ConstrainedQuadratic, check_constrained
from igl_face.errors import PluginError
from igl_face.mesh import Mesh
from igl_face.plugin import Param


class Biharmonic(Deformer):
    """k-harmonic interpolation of handle displacements (biharmonic for k = 2).

    Parameters
    ----------
    k : 1 (harmonic), 2 (biharmonic, the default) or 3 (triharmonic).

    Soft handles add ``sum_i w_i |p_i(D) - (t_i - p_i(V))|^2`` to ``1/2 tr(D^T Q D)``, with ``Q``
    scaled to unit mean diagonal so that the weights mean the same on any mesh size and scale.
    ``info`` holds ``path``: ``"groups"`` when the rigid-group responses were used, else
    ``"factor"``.
    """

    name: ClassVar[str] = "biharmonic"
    schema: ClassVar[dict[str, Param]] = {
        "k": Param(int, "order: 1 harmonic, 2 biharmonic, 3 triharmonic", low=1, high=3),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset({"soft_handles", "surface_handles", "rigid_invariant"})

    def __init__(self, *, k: int = 2) -> None:
        self.k = k

    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedBiharmonic:
        """Build the k-harmonic operator and factorise the reduced system."""
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k not in (1, 2, 3):
            raise PluginError(f"biharmonic: k must be 1, 2 or 3, got {self.k!r}")
        check_inputs(self.name, mesh, handles)
        return PreparedBiharmonic(mesh, handles, int(self.k))


class PreparedBiharmonic(PreparedDeformation):
    """Biharmonic deformation bound to one mesh and handle set, its system factorised."""

    def __init__(self, mesh: Mesh, handles: Handles, k: int) -> None:
        self.mesh = mesh
        self.handles = handles
        self.k = k
        L, m = cotangent_operators(mesh)
        Q = kharmonic_operator(L, m, k)
        check_constrained(Q, handles, mesh.n_vertices)
        self._rest_points = handles.points(mesh.V)
        self._quad = ConstrainedQuadratic(
            Q / Q.diagonal().mean(), handles, mesh.n_vertices, reference=self._rest_points
        )
        self._info: dict[str, Any] = {}

    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices ``(n,3) float64`` for ``targets (k,3)``; ``initial`` is ignored."""
        T = self.handles.check_targets(targets)
        D = self._quad.solve(T - self._rest_points)
        self._info = {"path": self._quad.last_path}
        return self.mesh.V + D
