"""As-rigid-as-possible deformation (Sorkine & Alexa 2007), as a ``deformer`` plugin.

Each iteration alternates a local step (the best rotation for every vertex or triangle, fitted
to its covariance matrix in closed form, ``igl_face.deform.rotations``) and a global step (the best
positions for those rotations: one back-substitution with the constrained cotangent Laplacian,
factorised once in ``prepare``, ``igl_face.deform.quadratic``). The energies are those of libigl
(``igl_face.deform.arap``): ``"spokes"`` (Sorkine & Alexa 2007), ``"spokes-and-rims"`` (Chao et al.
2010) and ``"elements"`` (one rotation per triangle). With the same energy, handles and number of
iterations the result is that of libigl's ``arap_solve`` computed in double precision throughout
(libigl fits its rotations in single precision, which moves its result by 1e-5 to 1e-4 of the
bounding-box diagonal after 10 iterations).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from igl_face.deform import Deformer, PreparedDeformation, check_inputs
from igl_face.deform.arap import ARAP_ENERGIES, arap_scatter, covariances
from igl_face.deform.handles import Handles
from igl_face.deform.laplacian import cotangent_weights, cotmatrix, laplacian_form
from igl_face.deform.quadratic import ConstrainedQuadratic
from igl_face.deform.rotations import METHODS, fit_rotations_sparse, fit_rotations_svd, scatter_rotations
from igl_face.errors import DeformError, PluginError
from igl_face.mesh import Mesh
from igl_face.plugin import Param
from igl_face.threads import single_blas_thread

MAX_ITERATIONS = 100_000
"""The most local/global iterations one solve may be asked for."""


class Arap(Deformer):
    """As-rigid-as-possible deformation (Sorkine & Alexa 2007) by local/global iterations.

    Parameters
    ----------
    energy : ``"spokes"``, ``"spokes-and-rims"`` (Chao et al. 2010) or ``"elements"``.
    iterations : number of local/global iterations; with ``tolerance``, the most to run.
    tolerance : stop once an iteration moves no vertex farther than ``tolerance`` times the
        bounding-box diagonal (``None``: always run ``iterations``).
    rotation_fit : ``"horn"`` (compiled closed form, default) or ``"svd"`` (numpy, the reference).

    Soft handles add ``sum_i w_i |p_i(U) - t_i|^2`` to the ARAP energy. ``solve`` starts, when
    no ``initial`` is given, from the rest mesh with the handle targets written in, as libigl
    2.6.3 does (a surface handle moves its three vertices by its displacement). ``info`` holds
    ``energies`` (the energy after each iteration, best rotations, soft terms included),
    ``initial_energy``, ``iterations``, ``converged`` and ``max_change`` (of the last iteration,
    relative to the bounding-box diagonal).
    """

    name = "arap"
    schema: ClassVar[dict[str, Param]] = {
        "energy": Param(str, "ARAP energy: one-ring spokes, spokes and rims, or per-triangle elements",
                        choices=ARAP_ENERGIES),
        "iterations": Param(int, "local/global iterations (with tolerance: the most to run)",
                            low=1, high=MAX_ITERATIONS),
        "tolerance": Param(float, "stop once no vertex moves farther than this times the diagonal (none: "
                           "always run iterations)", low=0.0, low_open=True, optional=True),
        "rotation_fit": Param(str, "rotation fit: compiled closed form (horn) or numpy SVD (the reference)",
                              choices=METHODS),
    }
    capabilities = frozenset({"soft_handles", "surface_handles", "rigid_invariant", "iterative"})

    def __init__(
        self,
        *,
        energy: str = "spokes-and-rims",
        iterations: int = 10,
        tolerance: float | None = None,
        rotation_fit: str = "horn",
    ) -> None:
        self.energy = energy
        self.iterations = iterations
        self.tolerance = tolerance
        self.rotation_fit = rotation_fit

    def _check_params(self) -> None:
        if self.energy not in ARAP_ENERGIES:
            raise PluginError(f"arap: energy must be one of {', '.join(ARAP_ENERGIES)}, got {self.energy!r}")
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, (int, np.integer)) \
                or self.iterations < 1:
            raise PluginError(f"arap: iterations must be an integer >= 1, got {self.iterations!r}")
        if self.tolerance is not None and not (
            isinstance(self.tolerance, (int, float)) and np.isfinite(self.tolerance) and self.tolerance > 0
        ):
            raise PluginError(f"arap: tolerance must be a positive number or None, got {self.tolerance!r}")
        if self.rotation_fit not in METHODS:
            raise PluginError(
                f"arap: rotation_fit must be one of {', '.join(METHODS)}, got {self.rotation_fit!r}"
            )

    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedArap:
        """Cotangent weights, the covariance scatter matrix and one factorisation of the system."""
        self._check_params()
        check_inputs(self.name, mesh, handles)
        return PreparedArap(self, mesh, handles)


class PreparedArap(PreparedDeformation):
    """ARAP bound to one mesh and handle set: scatter matrices built, system factorised."""

    def __init__(self, params: Arap, mesh: Mesh, handles: Handles) -> None:
        self.mesh = mesh
        self.handles = handles
        self.params = params.get_params()
        V0 = mesh.V
        self._V0 = V0
        C = cotangent_weights(V0, mesh.F)
        self._L = cotmatrix(V0, mesh.F, C)
        self._scatter = arap_scatter(V0, mesh.F, params.energy, C, (self._L.indptr, self._L.indices))
        self._A = self._scatter.matrix() if params.rotation_fit == "svd" else None
        self._rest = laplacian_form(self._L, V0)
        self._diag = max(mesh.bbox_diagonal, np.finfo(float).tiny)
        # E = tr(U^T (-L) U) - 2 tr(U^T rhs) + const  <=>  1/2 tr(U^T Q U) - tr(U^T B), Q = -2L, B = 2 rhs
        self._quad = ConstrainedQuadratic(-2.0 * self._L, handles, mesh.n_vertices)
        self._C = handles.constraint_matrix(mesh.n_vertices) if not handles.hard else None
        self._vertex = handles.is_vertex
        self._info: dict[str, Any] = {}

    def _start(self, targets: np.ndarray) -> np.ndarray:
        U = np.array(self._V0, dtype=np.float64, order="C")
        h = self.handles
        vi = self._vertex
        if vi.any():
            U[h.vertex_ids[vi, 0]] = targets[vi]
        if not vi.all():
            surf = ~vi
            disp = targets[surf] - h.points(self._V0)[surf]
            idx = h.vertex_ids[surf].ravel()
            wsum = np.bincount(idx, minlength=len(U)).astype(float)
            moved = np.zeros_like(U)
            np.add.at(moved, idx, np.repeat(disp, 3, axis=0))
            keep = np.ones(len(U), bool)
            keep[h.vertex_ids[vi, 0]] = False
            sel = (wsum > 0) & keep
            U[sel] += moved[sel] / wsum[sel, None]
        return U

    def _local(self, U: np.ndarray, P: np.ndarray) -> float:
        """Best rotations for ``U`` into ``P``; returns ``sum tr(P^T S)``."""
        sc = self._scatter
        if self._A is None:
            return fit_rotations_sparse(sc.indptr, sc.indices, sc.data, U, P)
        S = covariances(self._A, U)
        P[:] = fit_rotations_svd(S)
        return float(np.einsum("rij,rij->", P, S))

    def _energy(self, U: np.ndarray, fit: float, targets: np.ndarray) -> float:
        e = laplacian_form(self._L, U) + self._rest - 2.0 * fit
        if self._C is not None:
            res = self._C @ U - targets
            e += float(np.einsum("k,ki,ki->", self.handles.weights, res, res))
        return e

    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices ``(n,3) float64``; ``initial (n,3)`` starts from a previous result."""
        T = self.handles.check_targets(targets)
        U = self._start(T) if initial is None else _check_initial(initial, self._V0.shape)
        # The back-substitutions gain nothing from BLAS threads, whose spinning would stall the
        # compiled kernels' threads on a machine with few cores.
        with single_blas_thread():
            return self._iterate(T, U)

    def _iterate(self, T: np.ndarray, U: np.ndarray) -> np.ndarray:
        tol = self.params["tolerance"]
        n_iter = int(self.params["iterations"])
        sc = self._scatter
        P = np.empty((sc.n_rotations, 3, 3))
        B = np.empty_like(U)
        energies: list[float] = []
        initial_energy = float("nan")
        converged = False
        change = float("nan")
        it = 0
        while True:
            e = self._energy(U, self._local(U, P), T)
            if it == 0:
                initial_energy = e
            else:
                energies.append(e)
            if it == n_iter or converged:
                break
            scatter_rotations(sc.t_indptr, sc.t_indices, sc.t_data, P, B, 2.0)
            U_new = self._quad.solve(T, B)
            it += 1
            if tol is not None or it == n_iter:
                D = U_new - U
                change = float(np.sqrt(np.max(np.einsum("ij,ij->i", D, D)))) / self._diag
                converged = tol is not None and change < tol
            U = U_new
        self._info = {
            "energies": energies,
            "initial_energy": initial_energy,
            "iterations": it,
            "converged": converged,
            "max_change": change,
            "energy": self.params["energy"],
        }
        return U


def _check_initial(initial: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        U = np.array(initial, dtype=np.float64, order="C")
    except (TypeError, ValueError):
        raise DeformError("initial must be a numeric (n,3) array") from None
    if U.shape != shape:
        raise DeformError(f"initial must have shape {shape}, got {U.shape}")
    if not np.isfinite(U).all():
        raise DeformError("initial contains NaN or infinite values")
    return U
