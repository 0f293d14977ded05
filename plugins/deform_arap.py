"""As-rigid-as-possible deformation (Sorkine & Alexa 2007), as a ``deformer`` plugin.

Each iteration alternates a local step (the best rotation for every vertex or triangle, fitted
to its covariance matrix in closed form, ``igl_face.deform.rotations``) and a global step (the best
positions for those rotations: one back-substitution with the constrained cotangent Laplacian,
factorised once in ``prepare``, ``igl_face.deform.quadratic``). The energies are those of libigl
(``igl_face.deform.arap``): ``"spokes"`` (Sorkine & Alexa 2007), ``"spokes-and-rims"`` (Chao et al.
2010) and ``"elements"`` (one rotation per triangle). With the same energy, handles and number of
iterations, ``acceleration="none"`` gives libigl's ``arap_solve`` computed in double precision
throughout (libigl fits its rotations in single precision, which moves its result by 1e-5 to 1e-4
of the bounding-box diagonal after 10 iterations).

The local/global iteration is a fixed-point map ``U -> G(U)`` that lowers the energy every step
but converges linearly, slowly on large drags. Two accelerations keep its steps as a fallback:

- ``acceleration="lbfgs"`` (the default): L-BFGS on the energy with best rotations, with the
  constrained Laplacian as initial Hessian (Liu, Bouaziz, Kavan, "Quasi-Newton methods for
  real-time simulation of hyperelastic materials", ACM TOG 36(3), 2017): the local/global step
  is the gradient step preconditioned by that matrix, and the two-loop recursion over the last
  ``history`` steps turns it into a quasi-Newton step at the cost of one back-substitution.
- ``acceleration="anderson"``: Anderson acceleration of the fixed-point map (Walker & Ni 2011)
  as in Peng, Deng, Zhang and Zhang, "Anderson acceleration for geometry optimization and physics
  simulation", ACM TOG 37(4), 2018: the next iterate combines the last ``history`` images
  ``G(U_j)`` whose residuals ``G(U_j) - U_j`` combine to the least norm.

Both keep a step only if it lowers the energy (Armijo's condition for L-BFGS), otherwise take the
plain step ``G(U)`` and restart their history (Peng et al.'s energy safeguard). The energy at a
candidate costs nothing extra (its local step is the next iteration's), and where two energies
differ by less than the rounding of the expanded form they are compared summed term by term. So
the energy never increases from one iteration to the next, and the limit is a fixed point of the
plain map; a solve that can lower the energy no further stops (``criterion = "stationary"``).

An editor drags through one prepared solver, each ``solve`` starting from the last result.
Accelerated settings then start a step that continues the last one from the linear
extrapolation of the last two results (``PreparedArap.solve``): the response of the shape to a
small change of the targets is nearly linear, so the step starts within a few 1e-4 of its
converged energy where the last result is a few 1e-3 away (``benchmarks/deform.py --table
convergence --warm-only``).
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from igl_face.deform import Deformer, PreparedDeformation, check_inputs
from igl_face.deform.arap import ARAP_ENERGIES, arap_energy_terms, arap_scatter, covariances
from igl_face.deform.chunks import settle
from igl_face.deform.deformer import check_initial
from igl_face.deform.handles import Handles
from igl_face.deform.laplacian import cotangent_weights, cotmatrix, laplacian_form, locality_order
from igl_face.deform.quadratic import ConstrainedQuadratic
from igl_face.deform.rotations import (
    METHODS,
    fit_rotations_laplacian,
    fit_rotations_sparse,
    fit_rotations_svd,
    scatter_rotations,
)
from igl_face.errors import IglFaceError, PluginError
from igl_face.mesh import Mesh
from igl_face.plugin import Param
from igl_face.threads import single_blas_thread

ACCELERATIONS = ("anderson", "lbfgs", "none")

MAX_ITERATIONS = 100_000
"""The largest ``iterations`` accepted (a bound on the work one ``solve`` may do)."""

MAX_HISTORY = 50
"""The largest Anderson ``history`` accepted (the least-squares problem is ``history`` wide)."""

MAX_EXTRAPOLATION = 2.0
"""The farthest a drag is extrapolated, in steps as long as the last one."""

COARSE_TOLERANCE = 1e-6
"""The coarse solve of the ``coarse`` start stops at this relative energy decrease per iteration."""

ROUNDING = 1e-12
"""Relative rounding of the expanded energy ``tr(U^T (-L) U) + rest - 2 fit`` (to its terms' size):
comparisons closer than this are redone on the energy summed term by term."""

ARMIJO = 1e-4
"""L-BFGS accepts its full step when the energy falls by at least this fraction of the predicted decrease."""

CURVATURE_MIN = 1e-10
"""L-BFGS keeps a pair ``(s, y)`` only when ``s.y > CURVATURE_MIN |s| |y|`` (positive curvature)."""

ANDERSON_REGULARISATION = 1e-10
"""Tikhonov term of Anderson's small least-squares problem, relative to its largest diagonal
entry: keeps the combination bounded when the stored residual differences are nearly dependent."""


class Arap(Deformer):
    """As-rigid-as-possible deformation (Sorkine & Alexa 2007) by local/global iterations.

    Parameters
    ----------
    energy : ``"spokes"``, ``"spokes-and-rims"`` (Chao et al. 2010) or ``"elements"``.
    iterations : the most local/global iterations to run, 1 to ``MAX_ITERATIONS`` (100000).
    tolerance : stop once an iteration moves no vertex farther than ``tolerance`` times the
        bounding-box diagonal (``None``: no displacement criterion).
    energy_tolerance : stop once an iteration after the first lowers the energy by less than
        ``energy_tolerance`` times its value (``(E_prev - E) <= energy_tolerance * |E_prev|``;
        ``None``: no energy criterion). With neither criterion, exactly ``iterations`` run.
    rotation_fit : ``"horn"`` (compiled closed form, default) or ``"svd"`` (numpy, the reference).
    acceleration : ``"lbfgs"`` (default: L-BFGS with the Laplacian as initial Hessian, Liu et al.
        2017), ``"anderson"`` (Anderson acceleration, Peng et al. 2018), both with an energy
        safeguard, or ``"none"`` (the plain local/global iteration, libigl's ``arap_solve``).
    history : how many past steps L-BFGS or Anderson acceleration uses (1 to ``MAX_HISTORY``).
    coarse : ``None`` (default) or the fraction of the faces of a simplified mesh
        (``simplify_mesh``) on which a solve from the rest mesh first runs, accelerated settings
        only: its rotations, carried to the fine vertices through the vertex map, give the fine
        start by one global step (``PreparedArap._coarse_start``). Off by default (see below): it
        pays most on fine meshes whose coarse version keeps the shape (the subdivided bunny).

    Defaults: L-BFGS until an iteration lowers the energy by less than 1e-9 of itself, at most 500
    iterations: converged shapes for ``compare`` and ``edit``. L-BFGS is the default because on
    every mesh and drag measured (``benchmarks/deform.py --table convergence``: the shared bust,
    ``face.obj`` and a 112k-vertex bunny, bottom fixed and top turned 40 degrees and moved 20% of
    the diagonal, and the samples in ``meshes/``) it reaches the converged energy in fewer
    iterations and less time than the plain iteration and Anderson (iterations to 1e-3 of the
    converged energy: bust 25 against Anderson's 33 and the plain 195; ``face.obj`` 92 against
    914 and about 1200, Anderson stalling on its many obtuse triangles; bunny 275, the others not
    there in 150 s), and in drags through one prepared solver (iterations per 1%-of-the-diagonal
    step to 1e-3: 1 to 3 on the bust and ``face.obj``, 14 to 70 on the bunny).
    ``coarse`` stays off by default: no one fraction measured better on every mesh (iterations to
    1e-3: bunny 60 at 0.06 against 275; ``face.obj`` 77 at 0.06, 83 at 0.25, against 92; bust 18 at
    0.25 but 28 at 0.06, against 25).
    ``acceleration="none", iterations=10, energy_tolerance=None`` is libigl's default setting.

    Soft handles add ``sum_i w_i |p_i(U) - t_i|^2`` to the ARAP energy. ``solve`` starts, when
    no ``initial`` is given, from the rest mesh with the handle targets written in, as libigl
    2.6.3 does (a surface handle moves its three vertices by its displacement). ``info`` holds
    ``energies`` (the energy after each iteration, best rotations, soft terms included),
    ``initial_energy``, ``times`` (seconds from the start of ``solve`` to the end of each
    iteration), ``seconds`` (the whole solve), ``iterations``, ``converged``, ``criterion``
    (``"tolerance"``, ``"energy_tolerance"``, ``"stationary"`` (accelerated: the plain step lowers
    the energy no more) or ``"iterations"``: which stopping rule ended the solve), ``max_change``
    (of the last iteration, relative to the bounding-box diagonal), ``acceleration``,
    ``rejected`` (accelerated steps refused by the energy safeguard), ``start`` (``"rest"``,
    ``"initial"`` or ``"extrapolated"``: an accelerated drag through one prepared solver, see
    ``PreparedArap.solve``) and ``extrapolation`` (its ``c``, 0 if none). The start need not meet the
    handles (an ``initial`` from an earlier drag does not), so ``initial_energy`` bounds nothing;
    the energies after each iteration never increase with acceleration.
    """

    name = "arap"
    schema: ClassVar[dict[str, Param]] = {
        "energy": Param(str, "ARAP energy: one-ring spokes, spokes and rims, or per-triangle elements",
                        choices=ARAP_ENERGIES),
        "iterations": Param(int, "the most local/global iterations to run", low=1, high=MAX_ITERATIONS),
        "tolerance": Param(float, "stop once no vertex moves farther than this times the diagonal (none: "
                           "no displacement criterion)", low=0.0, low_open=True, optional=True),
        "energy_tolerance": Param(float, "stop once an iteration lowers the energy by less than this "
                                  "fraction of it (none: no energy criterion)", low=0.0, low_open=True,
                                  optional=True),
        "rotation_fit": Param(str, "rotation fit: compiled closed form (horn) or numpy SVD (the reference)",
                              choices=METHODS),
        "acceleration": Param(str, "L-BFGS with the Laplacian as initial Hessian, Anderson acceleration, "
                              "or the plain local/global iteration (libigl's)", choices=ACCELERATIONS),
        "history": Param(int, "past steps L-BFGS or Anderson acceleration uses", low=1, high=MAX_HISTORY),
        "coarse": Param(float, "start a solve from the rest mesh on a mesh simplified to this fraction of "
                        "the faces (none: no coarse start)", low=0.0, low_open=True, high=1.0,
                        optional=True),
    }
    capabilities = frozenset({"soft_handles", "surface_handles", "rigid_invariant", "iterative"})

    def __init__(
        self,
        *,
        energy: str = "spokes-and-rims",
        iterations: int = 500,
        tolerance: float | None = None,
        energy_tolerance: float | None = 1e-9,
        rotation_fit: str = "horn",
        acceleration: str = "lbfgs",
        history: int = 5,
        coarse: float | None = None,
    ) -> None:
        self.energy = energy
        self.iterations = iterations
        self.tolerance = tolerance
        self.energy_tolerance = energy_tolerance
        self.rotation_fit = rotation_fit
        self.acceleration = acceleration
        self.history = history
        self.coarse = coarse

    def _check_params(self) -> None:
        if self.energy not in ARAP_ENERGIES:
            raise PluginError(f"arap: energy must be one of {', '.join(ARAP_ENERGIES)}, got {self.energy!r}")
        _check_int("iterations", self.iterations, MAX_ITERATIONS)
        _check_int("history", self.history, MAX_HISTORY)
        for name in ("tolerance", "energy_tolerance"):
            value = getattr(self, name)
            if value is not None and not (
                isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
                and math.isfinite(value) and value > 0
            ):
                raise PluginError(f"arap: {name} must be a positive finite number or None, got {value!r}")
        c = self.coarse
        if c is not None and not (
            isinstance(c, (int, float, np.integer, np.floating)) and not isinstance(c, bool) and 0 < c < 1
        ):
            raise PluginError(f"arap: coarse must be a fraction in (0, 1) or None, got {self.coarse!r}")
        if self.rotation_fit not in METHODS:
            raise PluginError(
                f"arap: rotation_fit must be one of {', '.join(METHODS)}, got {self.rotation_fit!r}"
            )
        if self.acceleration not in ACCELERATIONS:
            raise PluginError(
                f"arap: acceleration must be one of {', '.join(ACCELERATIONS)}, got {self.acceleration!r}"
            )

    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedArap:
        """Cotangent weights, the covariance scatter matrix and one factorisation of the system."""
        self._check_params()
        check_inputs(self.name, mesh, handles)
        return PreparedArap(self, mesh, handles)


def _check_int(name: str, value: object, most: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= most:
        raise PluginError(f"arap: {name} must be an integer from 1 to {most}, got {value!r}")


class PreparedArap(PreparedDeformation):
    """ARAP bound to one mesh and handle set: scatter matrices built, system factorised.

    Its state is in a locality order of the vertices (``laplacian.locality_order``: ``_V0`` is
    ``mesh.V[_perm]``); ``solve`` takes and returns the mesh's own order.
    """

    def __init__(self, params: Arap, mesh: Mesh, handles: Handles) -> None:
        self.mesh = mesh
        self.handles = handles
        self.params = params.get_params()
        # Internally the vertices are renumbered so that one-ring neighbours lie close in memory
        # (the kernels gather them: a third of an iteration at 173k vertices); solve maps back.
        self._perm, self._inv = locality_order(mesh.n_vertices, mesh.F)
        V0 = np.ascontiguousarray(mesh.V[self._perm])
        F = self._inv[mesh.F]
        handles = Handles(self._inv[handles.vertex_ids], handles.bary, handles.targets, handles.weights,
                          handles.groups)
        self._V0 = V0
        self._F = F
        self._h = handles
        C = cotangent_weights(V0, F)
        self._cot = C
        self._L = cotmatrix(V0, F, C)
        self._scatter = arap_scatter(V0, F, params.energy, C, (self._L.indptr, self._L.indices))
        self._A = self._scatter.matrix() if params.rotation_fit == "svd" else None
        sc = self._scatter
        # the local step can evaluate tr(U^T (-L) U) in the same pass when its rows are L's
        self._fused = self._A is None and params.energy != "elements" and \
            np.array_equal(sc.indptr, self._L.indptr) and np.array_equal(sc.indices, self._L.indices)
        self._rest = laplacian_form(self._L, V0)
        self._diag = max(mesh.bbox_diagonal, np.finfo(float).tiny)
        # E = tr(U^T (-L) U) - 2 tr(U^T rhs) + const  <=>  1/2 tr(U^T Q U) - tr(U^T B), Q = -2L, B = 2 rhs
        self._Q = -2.0 * self._L
        self._quad = ConstrainedQuadratic(self._Q, handles, mesh.n_vertices)
        self._C = handles.constraint_matrix(mesh.n_vertices) if not handles.hard else None
        self._vertex = handles.is_vertex
        self._chain: list[tuple[np.ndarray, np.ndarray]] = []  # (targets, result) of the last drags
        self._projector: Any = None  # (C, factor of C C^T) for hard surface handles, on first use
        self._info: dict[str, Any] = {}
        self._t0 = 0.0
        self._coarse = self._prepare_coarse(params)

    def _prepare_coarse(self, params: Arap) -> tuple[Any, ...] | None:
        """The coarse solver, vertex map and handle map of the ``coarse`` start (or None)."""
        ratio = params.coarse
        h = self.handles
        if ratio is None or params.acceleration == "none" or not self._vertex.all():
            return None
        from igl_face.mesh.simplify import simplify_mesh

        simple = simplify_mesh(self.mesh, ratio=float(ratio))
        if simple.mesh.n_vertices >= self.mesh.n_vertices or simple.mesh.n_vertices < 4:
            return None
        vm = simple.vertex_map
        cv, first = np.unique(vm[h.vertex_ids[:, 0]], return_index=True)
        weights = None if h.weights is None else np.bincount(
            np.unique(vm[h.vertex_ids[:, 0]], return_inverse=True)[1], weights=h.weights)
        Vc = simple.mesh.V
        hc = Handles.from_vertices(cv, Vc[cv], weights=weights)
        energy = "spokes-and-rims" if params.energy == "elements" else params.energy
        coarse = params.set_params(coarse=None, energy=energy, energy_tolerance=COARSE_TOLERANCE)
        try:
            solver = coarse.prepare(simple.mesh, hc)
        except IglFaceError:  # e.g. a coarse system that is not positive definite: no coarse start
            return None
        return solver, vm, first, Vc[cv]

    def _coarse_start(self, T: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """The fine start from a coarse solve: the coarse handles move by their first fine handle's
        displacement; the coarse rotations, per fine vertex (``"elements"``: per fine face, its first
        corner's), give the fine positions by one global step."""
        solver, vm, first, rest = self._coarse
        h = self.handles
        Tc = rest + (T - h.points(self.mesh.V))[first]
        Uc = solver.solve(Tc)
        Pc = np.empty((solver._scatter.n_rotations, 3, 3))
        solver._local(np.ascontiguousarray(Uc[solver._perm]), Pc)  # in the coarse solver's order
        Pc = Pc[solver._inv]  # per coarse vertex of the coarse mesh
        # per fine rotation, in this solver's order (vertices renumbered; faces are not)
        idx = vm[self.mesh.F[:, 0]] if self.params["energy"] == "elements" else vm[self._perm]
        U = self._global(np.ascontiguousarray(Pc[idx]), T, np.empty_like(self._V0))
        i = solver.info
        return U, {"vertices": solver.mesh.n_vertices, "iterations": i["iterations"], "seconds": i["seconds"]}

    def _start(self, targets: np.ndarray) -> np.ndarray:
        U = np.array(self._V0, dtype=np.float64, order="C")
        h = self._h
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
            return fit_rotations_sparse(sc.indptr, sc.indices, sc.data, U, P, lazy=True)
        S = covariances(self._A, U)
        P[:] = fit_rotations_svd(S)
        return float(np.einsum("rij,rij->", P, S))

    def _local_form(self, U: np.ndarray, P: np.ndarray) -> tuple[float, float]:
        """``_local`` and ``laplacian_form(L, U)``, in one pass where the scatter has L's pattern."""
        sc = self._scatter
        if self._fused:
            return fit_rotations_laplacian(sc.indptr, sc.indices, sc.data, self._L.data, U, P, lazy=True)
        return self._local(U, P), laplacian_form(self._L, U)

    def _soft(self, U: np.ndarray, targets: np.ndarray) -> float:
        if self._C is None:
            return 0.0
        res = self._C @ U - targets
        return float(np.einsum("k,ki,ki->", self.handles.weights, res, res))

    def _energy(self, U: np.ndarray, fit: float, targets: np.ndarray) -> float:
        return laplacian_form(self._L, U) + self._rest - 2.0 * fit + self._soft(U, targets)

    def _evaluate(self, U: np.ndarray, P: np.ndarray, T: np.ndarray) -> float:
        """The local step at ``U`` (rotations into ``P``) and the energy there (expanded form)."""
        fit, lap = self._local_form(U, P)
        return lap + self._rest - 2.0 * fit + self._soft(U, T)

    def _evaluate_scaled(self, U: np.ndarray, P: np.ndarray, T: np.ndarray) -> tuple[float, float]:
        """``_evaluate`` and the size of its terms, which bounds its rounding."""
        fit, lap = self._local_form(U, P)
        soft = self._soft(U, T)
        return lap + self._rest - 2.0 * fit + soft, abs(lap) + abs(self._rest) + 2.0 * abs(fit) + soft

    def _accurate(self, U: np.ndarray, P: np.ndarray, T: np.ndarray) -> float:
        """The energy at ``U`` for its best rotations ``P``, summed term by term (no cancellation)."""
        terms = arap_energy_terms(self._V0, self._F, self._cot, self.params["energy"], U, P)
        return terms + self._soft(U, T)

    def _global(self, P: np.ndarray, T: np.ndarray, B: np.ndarray) -> np.ndarray:
        """The global step: the best positions for rotations ``P`` (``B`` is scratch)."""
        sc = self._scatter
        scatter_rotations(sc.t_indptr, sc.t_indices, sc.t_data, P, B, 2.0, lazy=True)
        return self._quad.solve(T, B)

    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices ``(n,3) float64``; ``initial (n,3)`` starts from a previous result.

        Accelerated settings extrapolate a drag: when ``initial`` is this solver's last result and
        that solve started from the one before or from the rest mesh (an editor's sequence of
        drags; the rest mesh counts as the result for the handles' rest points), and the targets
        move on along the last step (``T - T1 = c (T1 - T2) + r`` with ``|r| <= |T - T1| / 2``),
        the start is ``U1 + c (U1 - U2)``, the linear extrapolation of the last two results.
        ``info["start"]`` says which start was used (``"rest"``, ``"initial"``, ``"extrapolated"``).
        """
        self._t0 = time.perf_counter()
        T = self.handles.check_targets(targets)
        start, c = "rest", 0.0
        coarse_info = None
        if initial is None and self._coarse is not None:
            U, coarse_info = self._coarse_start(T)
            start = "coarse"
        elif initial is None:
            U = self._start(T)
        else:
            U = check_initial(initial, self._V0.shape)  # the mesh's order, as the chain keeps it
            start = "initial"
        chain = self._chain if initial is not None and self._chain and np.array_equal(
            U, self._chain[-1][1]) else []
        if self.params["acceleration"] != "none" and len(chain) >= 2:
            c = _drag_step(T, chain[-1][0], chain[-2][0])
            if c:
                U = U + c * (chain[-1][1] - chain[-2][1])
                start = "extrapolated"
        if initial is not None:
            U = np.ascontiguousarray(U[self._perm])  # into the locality order
        # The back-substitutions gain nothing from BLAS threads, whose spinning would stall the
        # compiled kernels' threads on a machine with few cores.
        # The kernels' helper threads may still be finishing a chunk taken over: settle them.
        with single_blas_thread():
            try:
                if self.params["acceleration"] == "anderson":
                    out = self._iterate_anderson(T, U)
                elif self.params["acceleration"] == "lbfgs":
                    out = self._iterate_lbfgs(T, U)
                else:
                    out = self._iterate(T, U)
            finally:
                settle()
        out = out[self._inv]
        # a solve from the rest mesh is a drag from the rest targets: its step can be extrapolated too
        V = self.mesh.V
        first = [(self.handles.points(V), V)] if initial is None else chain[-1:]
        self._chain = [*first, (T.copy(), out.copy())]
        self._info["start"] = start
        self._info["extrapolation"] = c
        self._info["coarse"] = coarse_info
        return out

    def _stopping(self) -> tuple[float | None, float | None, int]:
        p = self.params
        return p["tolerance"], p["energy_tolerance"], int(p["iterations"])

    def _change(self, U_new: np.ndarray, U: np.ndarray) -> float:
        D = U_new - U
        return float(np.sqrt(np.max(np.einsum("ij,ij->i", D, D)))) / self._diag

    def _iterate(self, T: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The plain local/global iteration (libigl's ``arap_solve``)."""
        t0 = time.perf_counter()
        tol, etol, n_iter = self._stopping()
        P = np.empty((self._scatter.n_rotations, 3, 3))
        B = np.empty_like(U)
        energies: list[float] = []
        times: list[float] = []
        initial_energy = float("nan")
        criterion = ""
        change = float("nan")
        it = 0
        while True:
            e = self._evaluate(U, P, T)
            if it == 0:
                initial_energy = e
            else:
                energies.append(e)
                times.append(time.perf_counter() - t0)
                # from the second iteration on: the start need not meet the handles
                if etol is not None and it > 1 and energies[-2] - e <= etol * abs(energies[-2]):
                    criterion = criterion or "energy_tolerance"
            if criterion:
                break
            if it == n_iter:
                criterion = "iterations"
                break
            U_new = self._global(P, T, B)
            it += 1
            if tol is not None or it == n_iter:
                change = self._change(U_new, U)
                if tol is not None and change < tol:
                    criterion = "tolerance"
            U = U_new
        self._info = _info(self, energies, times, initial_energy, it, criterion, change, 0, t0)
        return U

    def _iterate_anderson(self, T: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Anderson-accelerated local/global iteration with the energy safeguard (Peng et al. 2018).

        With ``G`` the local/global map and ``F(U) = G(U) - U`` its residual, the candidate after
        ``U_k`` is ``G(U_k) - dG theta``, where the rows of ``dG`` and ``dF`` are the differences of
        the last ``history`` images and residuals and ``theta`` minimises ``|F(U_k) - dF theta|``
        (type-II Anderson, Walker & Ni 2011). It is accepted if its energy is below ``E(U_k)``;
        otherwise the plain ``G(U_k)`` (whose energy is never above ``E(U_k)``) is taken and the
        history starts again from it. Every candidate is a combination of global-step results,
        so it meets hard handles exactly (their rows of ``dG`` are zero).
        """
        run = _Run(self, T, U)
        m = int(self.params["history"])
        n = U.size
        dG = np.zeros((m, n))  # ring buffers of image and residual differences, one row each
        dF = np.zeros((m, n))
        gram = np.zeros((m, m))  # dF dF^T
        count = 0
        slot = 0
        g_prev = np.empty(n)
        f_prev = np.empty(n)
        have_prev = False
        while not run.done:
            G = self._global(run.P, T, run.B)
            g = G.ravel()
            f = g - run.U.ravel()
            if have_prev:
                dG[slot] = g - g_prev
                dF[slot] = f - f_prev
                gram[slot, :] = dF @ dF[slot]
                gram[:, slot] = gram[slot, :]
                slot = (slot + 1) % m
                count = min(count + 1, m)
            g_prev[:] = g
            f_prev[:] = f
            have_prev = True
            if count:
                rows = np.arange(count)
                H = gram[np.ix_(rows, rows)]
                reg = ANDERSON_REGULARISATION * max(float(np.max(np.diag(H))), np.finfo(float).tiny)
                try:
                    theta = np.linalg.solve(H + reg * np.eye(count), dF[rows] @ f)
                except np.linalg.LinAlgError:  # pragma: no cover - regularised, so not singular
                    theta = np.full(count, np.nan)
                if np.isfinite(theta).all() and run.try_step((g - theta @ dG[rows]).reshape(U.shape)):
                    continue
                count = 0
                slot = 0
            run.plain_step(G)
        return run.finish()

    def _meet_handles(self, U: np.ndarray, T: np.ndarray) -> np.ndarray:
        """``U`` moved the least (``C^T (C C^T)^{-1}`` of the residual) onto hard surface handles.

        L-BFGS combines past steps, each feasible only to rounding; its recursion can amplify
        that rounding along the constraints (their gradient rows are not zero), so candidates are
        put back on them. Vertex handles need nothing: their rows of every step are exactly zero.
        """
        if self.handles.weights is not None or self._vertex.all():
            return U
        if self._projector is None:
            import scipy.sparse.linalg as spla

            C = self._h.constraint_matrix(self.mesh.n_vertices)  # in the locality order, as U
            self._projector = (C, spla.factorized(sp.csc_matrix(C @ C.T)))
        C, solve = self._projector
        R = T - C @ U
        return U + C.T @ np.column_stack([solve(R[:, j]) for j in range(3)])

    def _gradient(self, U: np.ndarray, P: np.ndarray, T: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``dE/dU (n,3)`` at ``U`` whose best rotations are ``P`` (envelope theorem: ``Q U - B(P)``)."""
        sc = self._scatter
        scatter_rotations(sc.t_indptr, sc.t_indices, sc.t_data, P, B, 2.0, lazy=True)
        g = self._Q @ U
        g -= B
        if self._C is not None:
            res = self._C @ U - T
            g += 2.0 * (self._C.T @ (self.handles.weights[:, None] * res))
        return g

    def _iterate_lbfgs(self, T: np.ndarray, U: np.ndarray) -> np.ndarray:
        """L-BFGS on the ARAP energy with the constrained Laplacian as initial Hessian (Liu et al. 2017).

        The energy with best rotations, ``E(U) = min_R E(U, R)``, has gradient ``Q U - B(R(U))``;
        the local/global step is the gradient step preconditioned by the system matrix ``Q``,
        ``G(U) - U = -Q^{-1} grad E(U)`` (on the unknowns the hard handles leave free). L-BFGS's
        two-loop recursion with ``H0 = gamma Q^{-1}`` turns it into a quasi-Newton step from the
        last ``history`` pairs ``(s, y)``, where ``gamma = s.y / y.Q^{-1}y`` of the newest pair
        (Nocedal & Wright, "Numerical optimization", eq. 7.20, in the metric of ``Q``): ``Q``
        majorises the energy's curvature, most along the bending modes that converge slowly, and
        the scaling lengthens every step by what the last pair measured (a quarter fewer
        iterations on the benchmark's drags). ``Q^{-1} grad`` is one back-substitution per
        iteration and ``Q^{-1} y`` the difference of two of them, so the scaling costs no solve.
        The full step is taken when it meets Armijo's condition; otherwise the plain local/global
        step (a sure decrease) and the history starts again. Steps are zero on hard-handle vertices.
        """
        run = _Run(self, T, U)
        m = int(self.params["history"])
        zero_targets = np.zeros_like(T)
        S: list[np.ndarray] = []
        Y: list[np.ndarray] = []
        Z: list[np.ndarray] = []  # Q^{-1} y of each pair
        grad = self._gradient(run.U, run.P, T, run.B)
        pre = self._quad.solve(zero_targets, grad)  # Q^{-1} grad
        while not run.done:
            stepped = False
            if S:
                q = grad.copy()
                r = pre.copy()  # Q^{-1} q, updated alongside q
                coef = []
                for s_i, y_i, z_i in zip(reversed(S), reversed(Y), reversed(Z), strict=True):
                    rho = 1.0 / float(np.vdot(y_i, s_i))
                    a = rho * float(np.vdot(s_i, q))
                    q -= a * y_i
                    r -= a * z_i
                    coef.append((a, rho))
                r *= float(np.vdot(S[-1], Y[-1])) / float(np.vdot(Y[-1], Z[-1]))
                for (a, rho), s_i, y_i in zip(reversed(coef), S, Y, strict=True):
                    r += (a - rho * float(np.vdot(y_i, r))) * s_i
                slope = -float(np.vdot(grad, r))
                U_old = run.U
                if slope < 0 and run.try_step(self._meet_handles(U_old - r, T), ARMIJO * slope):
                    stepped = True
                else:
                    S.clear()
                    Y.clear()
                    Z.clear()
            if not stepped:
                U_old = run.U
                if not run.plain_step(self._global(run.P, T, run.B)):
                    break
            grad_new = self._gradient(run.U, run.P, T, run.B)
            pre_new = self._quad.solve(zero_targets, grad_new)
            s_k = run.U - U_old
            y_k = grad_new - grad
            sy = float(np.vdot(s_k, y_k))
            # not the first step's pair: the start need not meet surface handles, its step would
            # carry that correction into every later direction
            if run.it > 1 and sy > CURVATURE_MIN * float(np.linalg.norm(s_k)) * float(np.linalg.norm(y_k)):
                S.append(s_k)
                Y.append(y_k)
                Z.append(pre_new - pre)
                if len(S) > m:
                    S.pop(0)
                    Y.pop(0)
                    Z.pop(0)
            grad, pre = grad_new, pre_new
        return run.finish()

class _Run:
    """The state of one accelerated solve: iterate, energy, rotations, history of energies, stopping."""

    def __init__(self, prepared: PreparedArap, T: np.ndarray, U: np.ndarray) -> None:
        self.t0 = prepared._t0 or time.perf_counter()  # from the start of solve (a coarse start's time)
        self.prepared = prepared
        self.T = T
        self.tol, self.etol, self.n_iter = prepared._stopping()
        self.U = U
        self.P = np.empty((prepared._scatter.n_rotations, 3, 3))
        self._P_try = np.empty_like(self.P)
        self.B = np.empty_like(U)
        self.e, self.scale = prepared._evaluate_scaled(U, self.P, T)
        self.accurate = False  # energies summed term by term, once differences near the rounding
        self.initial_energy = self.e
        self.energies: list[float] = []
        self.times: list[float] = []
        self.it = 0
        self.rejected = 0
        self.criterion = ""
        self.change = float("nan")
        self.done = self.n_iter == 0

    def _energy_of(self, U: np.ndarray, bound: float) -> float:
        """The energy at ``U`` (its rotations into the spare buffer), compared against ``bound``:
        summed term by term once the expanded form's rounding could decide the comparison."""
        p = self.prepared
        e, scale = p._evaluate_scaled(U, self._P_try, self.T)
        if not self.accurate and abs(e - bound) <= ROUNDING * max(scale, self.scale):
            self.accurate = True
            shift = p._accurate(self.U, self.P, self.T) - self.e
            self.e += shift
            bound += shift
            if self.energies:
                self.energies[-1] = self.e
        if self.accurate:
            e = p._accurate(U, self._P_try, self.T)
        self.scale = scale
        return e

    def try_step(self, cand: np.ndarray, margin: float = 0.0) -> bool:
        """Move to ``cand`` if its energy is below the current one plus ``margin`` (<= 0)."""
        e_try = self._energy_of(cand, self.e + margin)
        if e_try < self.e + margin:
            self._accept(cand, e_try)
            return True
        self.rejected += 1
        return False

    def plain_step(self, G: np.ndarray) -> bool:
        """Move to the global step's result ``G``; at a fixed point (no decrease left but rounding)
        stay and stop (``criterion = "stationary"``). The first step is always taken: a caller's
        ``initial`` need not meet the handles, so its energy is no bound."""
        e_new = self._energy_of(G, self.e)
        if e_new > self.e and self.it > 0:
            self.criterion = "stationary"
            self.done = True
            return False
        self._accept(G, e_new)
        return True

    def _accept(self, U_new: np.ndarray, e_new: float) -> None:
        self.P, self._P_try = self._P_try, self.P
        self.change = self.prepared._change(U_new, self.U)
        e_old = self.e
        self.U, self.e = U_new, e_new
        self.it += 1
        self.energies.append(e_new)
        self.times.append(time.perf_counter() - self.t0)
        if self.tol is not None and self.change < self.tol:
            self.criterion = "tolerance"
        elif self.etol is not None and self.it > 1 and e_old - e_new <= self.etol * abs(e_old):
            self.criterion = "energy_tolerance"
        elif self.it >= self.n_iter:
            self.criterion = "iterations"
        self.done = bool(self.criterion)

    def finish(self) -> np.ndarray:
        p = self.prepared
        p._info = _info(p, self.energies, self.times, self.initial_energy, self.it, self.criterion,
                        self.change, self.rejected, self.t0)
        return self.U


def _drag_step(T: np.ndarray, T1: np.ndarray, T2: np.ndarray) -> float:
    """``c`` of ``T - T1 = c (T1 - T2) + r`` (least squares) if the targets move on along the last
    step (``c > 0``, ``|r| <= |T - T1| / 2``, ``c <= MAX_EXTRAPOLATION``), else 0."""
    d, d1 = T - T1, T1 - T2
    dd = float(np.vdot(d1, d1))
    if dd == 0.0:
        return 0.0
    c = float(np.vdot(d, d1)) / dd
    if not 0.0 < c <= MAX_EXTRAPOLATION or np.linalg.norm(d - c * d1) > 0.5 * np.linalg.norm(d):
        return 0.0
    return c


def _info(p: PreparedArap, energies: list[float], times: list[float], initial_energy: float, it: int,
          criterion: str, change: float, rejected: int, t0: float) -> dict[str, Any]:
    return {
        "energies": energies,
        "initial_energy": initial_energy,
        "times": times,
        "seconds": time.perf_counter() - t0,
        "iterations": it,
        "converged": criterion in ("tolerance", "energy_tolerance", "stationary"),
        "criterion": criterion,
        "max_change": change,
        "energy": p.params["energy"],
        "acceleration": p.params["acceleration"],
        "rejected": rejected,
    }

