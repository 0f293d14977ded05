"""k-harmonic deformation (Botsch & Sorkine 2008; libigl tutorials 401 and 402), as a plugin.

The handles' displacements are interpolated by the k-harmonic field that minimises
``1/2 tr(D^T Q D)`` with ``Q = -L (M^-1 (-L))^(k-1)``, ``L`` the cotangent Laplacian and ``M`` the
Voronoi mass matrix: libigl's ``harmonic(V, F, b, bc, k)`` discretisation, so that with vertex
handles the result is ``V + igl.harmonic(V, F, b, T - V[b], k)``. The problem is linear:
``prepare`` factorises the reduced system once; ``solve`` is one back-substitution for the three
coordinates, or, when every handle group moves affinely (a rigid drag of the rest points), one dense
product with precomputed responses (``igl_face.quadratic``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import igl
import numpy as np
import scipy.sparse as sp

from igl_face.deform import Deformer, PreparedDeformation
from igl_face.errors import DeformError, HandleError, PluginError
from igl_face.handles import Handles
from igl_face.mesh import Mesh
from igl_face.quadratic import ConstrainedQuadratic, unconstrained_components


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


def kharmonic_operator(L: sp.spmatrix, m: np.ndarray, k: int) -> sp.csr_matrix:
    """``Q (n,n)`` sparse: ``-L (M^-1 (-L))^(k-1)`` for the cotangent ``L`` and masses ``m (n,)``.

    As libigl's ``harmonic(L, M, k, Q)``; symmetric positive semi-definite (constants in its kernel).
    """
    K = -sp.csr_matrix(L)
    Q = K
    Mi = sp.diags(1.0 / m)
    for _ in range(k - 1):
        Q = Q @ Mi @ K
    Q = sp.csr_matrix(Q)
    return sp.csr_matrix((Q + Q.T) * 0.5)


def cotangent_operators(mesh: Mesh) -> tuple[sp.csr_matrix, np.ndarray]:
    """libigl's cotangent Laplacian ``L (n,n)`` and Voronoi vertex areas ``m (n,)`` of ``mesh``.

    Raises ``DeformError`` for vertices with no area (unreferenced, or only in degenerate faces).
    """
    V, F = mesh.V, mesh.F
    n = len(V)
    L = sp.csr_matrix(igl.cotmatrix(V, F))
    m = np.zeros(n)
    d = np.asarray(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal(), dtype=np.float64)
    m[: len(d)] = d  # libigl sizes the mass matrix by the largest face index
    if L.shape != (n, n):
        L.resize((n, n))
    if not (np.isfinite(L.data).all() and np.isfinite(m).all()):
        raise DeformError("the mesh has degenerate faces: its cotangent weights are not finite")
    bad = np.flatnonzero(~(m > 0))
    if bad.size:
        raise DeformError(
            f"{bad.size} vertices have zero area (unreferenced, or only in degenerate faces), "
            f"first is vertex {int(bad[0])}; clean the mesh first"
        )
    return L, m


def check_inputs(name: str, mesh: object, handles: object) -> None:
    """Raise unless ``mesh`` is a ``Mesh`` and ``handles`` valid ``Handles`` for it."""
    if not isinstance(mesh, Mesh):
        raise DeformError(f"{name}: mesh must be an igl_face.Mesh, got {type(mesh).__name__}")
    if not isinstance(handles, Handles):
        raise HandleError(f"{name}: handles must be igl_face.Handles, got {type(handles).__name__}")
    handles.check(mesh.n_vertices)


def check_constrained(Q: sp.spmatrix, handles: Handles, n: int) -> None:
    """Raise ``DeformError`` if a connected part of the mesh holds no handle (its shape is free)."""
    constrained = np.zeros(n, bool)
    constrained[handles.vertices[handles.bary > 0]] = True
    free = unconstrained_components(Q, constrained)
    if free.size:
        raise DeformError(
            f"{free.size} connected part(s) of the mesh have no handle (for example the part with "
            f"vertex {int(free[0])}); add a handle to each part"
        )
