"""Laplacian surface editing (Sorkine et al. 2004), as a ``deformer`` plugin.

The differential coordinates ``δ = L V`` of the rest mesh are kept, in the least-squares sense,
while the handles are met: ``min_x |L x - δ|^2_W``. With ``weights="cotangent"``, ``L`` is the
cotangent Laplacian and ``W = M^-1`` the inverse Voronoi areas (so the energy integrates the squared
change of the mean-curvature normal; its normal equations are the biharmonic system ``L M^-1 L``);
with ``weights="uniform"``, ``L = I - D^-1 A`` (each vertex minus the mean of its neighbours, as in
Sorkine et al.) and ``W = I``.

The linear form (``rotate=False``) keeps ``δ`` in its rest orientation, so a large drag shears the
details. The rotated form (``rotate=True``) turns each ``δ_i`` by a rotation ``R_i`` that follows
the deformation and solves ``min_x |L x - R δ|^2_W`` with the same factorisation:

1. each handle group's rotation is fitted to its targets (Kabsch/Horn; identity for groups of fewer
   than three non-collinear points), and spread over the surface by blending with the groups'
   biharmonic weights (the handle-driven propagation of Zayer et al. 2005, "Harmonic guidance for
   surface deformation"). With ``rotations="blend"`` the blend ``sum_g w_ig R_g`` is used
   as is: it is linear in the group rotations, so when every group's targets are an affine image
   of its rest points (rigid drags, as in the libigl tutorials) the solve is one dense product with
   responses precomputed in ``prepare``. Where groups turned ``θ`` apart meet, the blend shortens
   the details by up to ``1 - cos(θ/2)`` (8% at 45 degrees); ``rotations="project"`` projects each
   blend back onto a rotation, which costs a back-substitution and a batched rotation fit, and
   has the fast path only when all groups turn alike (then the two agree). One refit round (below)
   removes most of the difference: on the bar sample (49-degree twist) the ARAP energy after
   step 1 is 0.303 (blend) vs 0.269 (project), after one round 0.1739 vs 0.1738 (the linear form:
   1.08); but at 115 degrees the blend alone shortens the details more than the linear form does.
   The default, ``"auto"``, blends while no two groups turn more than 30 degrees apart (the
   benchmark's 20-degree drag: energy 0.02275 vs 0.02258 projected) and projects beyond;
2. ``iterations`` rounds then refit every vertex's rotation to its deformed one-ring spokes
   (weights ``|w_ij|``, closed form, ``igl_face.deform.rotations``) and re-solve: the iterative rotation
   of differential coordinates of Lipman et al. 2004 ("Differential coordinates for interactive
   mesh editing"), in the local/global form of Sorkine & Alexa 2007. A solve from ``initial``
   skips step 1 and runs at least one round, so a drag that passes its last result refines as it
   goes.

The refitted (and projected) rotations are exact rotations, not the linearised similarity
transforms of Sorkine et al. 2004 (whose coupled ``3n x 3n`` system costs far more to factorise),
so large turns do not scale the details, and a rigid motion of all handles moves the mesh rigidly
(the blend is then that rotation too: the group weights sum to one).

Cost: the linear form is one back-substitution per solve, or, when every handle group moves
affinely, one dense product with responses precomputed in ``prepare`` (``igl_face.deform.quadratic``).
So is step 1 of the rotated form with blended rotations (6 ms at 112k vertices, two groups); a
refit round costs a batched rotation fit and a back-substitution (about 0.09 s at 112k). The
default ``iterations=1`` keeps quality (the ARAP energy after step 1 alone is 1.75x that after
one round on the bar sample and the benchmark bunny); ``iterations=0`` is the interactive
setting. The responses take ``24 n g`` bytes (``g <= 16`` groups, at most ``RESPONSE_BUDGET``;
above it the normal path is used).

Both forms are solved for the displacement ``x - V`` (exact at rest). With cotangent weights the
linear form equals the biharmonic deformer (``k = 2``), as Botsch & Sorkine 2008 point out.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from igl_face.deform import Deformer, PreparedDeformation, check_inputs
from igl_face.deform.arap import arap_scatter
from igl_face.deform.deformer import check_initial
from igl_face.deform.handles import Handles
from igl_face.deform.laplacian import cotangent_operators, cotangent_weights
from igl_face.deform.quadratic import ConstrainedQuadratic, check_constrained
from igl_face.deform.rotations import fit_rotations, fit_rotations_sparse
from igl_face.errors import DeformError, PluginError
from igl_face.mesh import Mesh
from igl_face.plugin import Param
from igl_face.threads import single_blas_thread

WEIGHTS = ("cotangent", "uniform")
ROTATIONS = ("auto", "project", "blend")
MAX_GROUPS = 16
BLEND_ANGLE = 30.0
"""``rotations="auto"`` blends without projecting while no two groups turn further apart (degrees)."""
RESPONSE_BUDGET = 256 * 2**20
"""Bytes the precomputed rotation responses ``(n, 3g)`` may take; above it, no rigid-group fast path."""


class Laplacian(Deformer):
    """Laplacian surface editing: keep the differential coordinates while meeting the handles.

    Parameters
    ----------
    rotate : turn the differential coordinates with the deformation (handle-group rotations
        blended over the surface, then refitted to each one ring); ``False``: the linear form.
    weights : ``"cotangent"`` (with inverse-area weighting) or ``"uniform"``.
    iterations : rounds of per-vertex rotation refits when ``rotate`` is true (see the module doc;
        with uniform weights, many rounds can drift on irregular meshes).
    rotations : how step 1 spreads the group rotations: ``"project"`` blends them with the groups'
        weights and projects each blend onto the nearest rotation; ``"blend"`` keeps the linear
        blend ``sum_g w_ig R_g`` (it shortens details where groups turned differently meet, by
        ``1 - cos(θ/2)`` halfway between groups turned ``θ`` apart, which the refit rounds undo);
        ``"auto"`` blends while no two groups turn more than ``BLEND_ANGLE`` (30 degrees: at most
        3.4% shorter) apart, and projects beyond. The blend is linear in the group rotations, so
        when every group moves rigidly the first solve is one dense product with responses
        precomputed in ``prepare``; projection has that fast path only when all groups turn alike
        (then the two agree).

    Soft handles add ``sum_i w_i |p_i(x) - t_i|^2`` to ``1/2 |L x - δ|^2_W`` scaled so that the
    system matrix has unit mean diagonal. ``info`` holds ``path`` of the first solve (``"groups"``
    for the precomputed rigid-group responses, ``"factor"``, or ``"initial"``), ``iterations``
    (rounds run) and, in the rotated form, ``energies`` (``|L x - R δ|^2_W`` after each solve,
    relative to ``|δ|^2_W``; a first solve on the ``"groups"`` path records none, as evaluating it
    would cost more than the solve).
    """

    name: ClassVar[str] = "laplacian"
    schema: ClassVar[dict[str, Param]] = {
        "rotate": Param(bool, "turn the differential coordinates with the deformation (false: linear form)"),
        "weights": Param(str, "Laplacian weights", choices=WEIGHTS),
        "iterations": Param(int, "rounds of per-vertex rotation refits (rotated form)", low=0, high=1000),
        "rotations": Param(str, "how the first solve spreads group rotations (see the class doc)",
                           choices=ROTATIONS),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset(
        {"soft_handles", "surface_handles", "rigid_invariant", "iterative"}
    )

    def __init__(
        self,
        *,
        rotate: bool = True,
        weights: str = "cotangent",
        iterations: int = 1,
        rotations: str = "auto",
    ) -> None:
        self.rotate = rotate
        self.weights = weights
        self.iterations = iterations
        self.rotations = rotations

    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedLaplacian:
        """Build the Laplacian and the differential coordinates; factorise the system once."""
        if not isinstance(self.rotate, (bool, np.bool_)):
            raise PluginError(f"laplacian: rotate must be True or False, got {self.rotate!r}")
        if self.weights not in WEIGHTS:
            raise PluginError(f"laplacian: weights must be one of {', '.join(WEIGHTS)}, got {self.weights!r}")
        it = self.iterations
        if isinstance(it, bool) or not isinstance(it, (int, np.integer)) or it < 0:
            raise PluginError(f"laplacian: iterations must be an integer >= 0, got {it!r}")
        if self.rotations not in ROTATIONS:
            raise PluginError(
                f"laplacian: rotations must be one of {', '.join(ROTATIONS)}, got {self.rotations!r}"
            )
        check_inputs(self.name, mesh, handles)
        return PreparedLaplacian(mesh, handles, bool(self.rotate), self.weights, int(it), self.rotations)


class PreparedLaplacian(PreparedDeformation):
    """Laplacian editing bound to one mesh and handle set, its system factorised."""

    def __init__(
        self, mesh: Mesh, handles: Handles, rotate: bool, weights: str, iterations: int,
        rotations: str = "auto",
    ) -> None:
        self.mesh = mesh
        self.handles = handles
        self.rotate = rotate
        self.iterations = iterations
        self.rotations = rotations
        V, F, n = mesh.V, mesh.F, mesh.n_vertices
        if weights == "cotangent":
            L, m = cotangent_operators(mesh)
            Lop = sp.csr_matrix(-L)
            w = 1.0 / m
        else:
            Lop, w = uniform_laplacian(F, n), np.ones(n)
        LtW = sp.csr_matrix(Lop.T @ sp.diags(w))
        Q = sp.csr_matrix(LtW @ Lop)
        Q = (Q + Q.T) * 0.5
        check_constrained(Q, handles, n)
        scale = 1.0 / Q.diagonal().mean()
        self._LtW = LtW * scale
        self._Lop, self._w = Lop, w
        self._delta = np.ascontiguousarray(Lop @ V)
        self._delta_norm = max(float(np.einsum("i,ij,ij->", w, self._delta, self._delta)), 1e-300)
        self._rest_points = handles.points(V)
        # solved for the displacement x - V: exact at rest, and B = 0 in the linear form
        self._quad = ConstrainedQuadratic(Q * scale, handles, n, reference=self._rest_points)
        if rotate:
            Cw = np.abs(cotangent_weights(V, F)) if weights == "cotangent" else np.full(F.shape, 0.5)
            self._scatter = arap_scatter(V, F, "spokes", Cw)  # the one-ring spokes, weights |w_ij|
            self._prepare_group_rotations()
        self._info: dict[str, Any] = {}

    def _prepare_group_rotations(self) -> None:
        """Per handle group: rest points centred, and the group's smooth weight field ``(n,)``."""
        h = self.handles
        labels = np.unique(h.groups)
        if len(labels) > MAX_GROUPS:
            groups = [np.arange(h.k)]
            W = np.ones((self.mesh.n_vertices, 1))
        else:
            groups = [np.flatnonzero(h.groups == g) for g in labels]
            W = np.empty((self.mesh.n_vertices, len(groups)))
            for gi, rows in enumerate(groups):
                ind = np.zeros((h.k, 3))
                ind[rows] = 1.0
                W[:, gi] = self._quad.solve(ind)[:, 0]
        self._groups = []
        for rows in groups:
            Pc = self._rest_points[rows] - self._rest_points[rows].mean(axis=0)
            s = np.linalg.svd(Pc, compute_uv=False) if len(rows) >= 3 else np.zeros(1)
            turns = len(s) >= 2 and s[1] > 1e-9 * s[0]
            self._groups.append((rows, Pc, turns))
        self._W = W
        self._resp: np.ndarray | None = None
        n, g = W.shape
        if self._quad.has_fast_path and len(labels) <= MAX_GROUPS and n * 3 * g * 8 <= RESPONSE_BUDGET:
            # x - V is linear in the blended rotations: the response to group g's field w_g R_g δ is
            # r_g R_g^T, with r_g the response to w_g δ (the solve treats the 3 columns alike)
            # all groups' responses and the response to δ in one back-substitution of 3g + 3 columns
            fields = np.concatenate([W[:, gi:gi + 1] * self._delta for gi in range(g)] + [self._delta],
                                    axis=1)
            resp = self._quad.solve_columns(np.zeros((h.k, 3 * g + 3)), self._LtW @ fields)
            self._resp = np.ascontiguousarray(resp[:, :3 * g])
            self._resp_delta = np.ascontiguousarray(resp[:, 3 * g:])

    def _group_fits(self, T: np.ndarray) -> np.ndarray | None:
        """``(g,3,3)`` each group's best-fit rotation (identity if it cannot turn); None if all are."""
        S = np.zeros((len(self._groups), 3, 3))
        any_turn = False
        for gi, (rows, Pc, turns) in enumerate(self._groups):
            if turns:
                Tc = T[rows] - T[rows].mean(axis=0)
                S[gi] = Tc.T @ Pc
                any_turn = True
            else:
                S[gi] = np.eye(3)
        if not any_turn:
            return None
        Rg = fit_rotations(S)
        if np.abs(Rg - np.eye(3)).max() == 0.0:
            return None
        return Rg

    def _blends(self, Rg: np.ndarray) -> bool:
        """Whether step 1 keeps the linear blend of the group rotations ``Rg (g,3,3)``."""
        if self.rotations != "auto":
            return self.rotations == "blend"
        cos = (np.einsum("gab,hab->gh", Rg, Rg) - 1.0) * 0.5
        return bool(cos.min() >= np.cos(np.radians(BLEND_ANGLE)))

    def _first_solve(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, str]:
        """Step 1: ``(X, target δ, path)``; no target δ on the rigid-group path (it is not formed)."""
        V = self.mesh.V
        Rg = self._group_fits(T)
        if Rg is None:
            X = V + self._quad.solve(T - self._rest_points)
            path = self._quad.last_path
            return X, None if path == "groups" else self._delta, path
        alike = np.abs(Rg - Rg[:1]).max() <= 1e-12
        blend = self._blends(Rg)
        D = T - self._rest_points
        if self._resp is not None and (blend or alike) and self._quad.moves_groups_affinely(D):
            with single_blas_thread():
                X = V + self._quad.solve(D)
                X += self._resp @ Rg.transpose(0, 2, 1).reshape(-1, 3)
                X -= self._resp_delta
            return X, None, "groups"
        R = np.einsum("ng,gab->nab", self._W, Rg)
        if not blend:
            R = fit_rotations(R)
        rdelta = np.einsum("nab,nb->na", R, self._delta)
        X = V + self._quad.solve(T - self._rest_points, self._LtW @ (rdelta - self._delta))
        return X, rdelta, self._quad.last_path

    def _energy(self, X: np.ndarray, target_delta: np.ndarray) -> float:
        r = self._Lop @ X - target_delta
        return float(np.einsum("i,ij,ij->", self._w, r, r)) / self._delta_norm

    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices ``(n,3) float64`` for ``targets (k,3)``."""
        T = self.handles.check_targets(targets)
        V = self.mesh.V
        if not self.rotate:
            X = V + self._quad.solve(T - self._rest_points)
            self._info = {"path": self._quad.last_path, "iterations": 0}
            return X
        if initial is None:
            X, rdelta, path = self._first_solve(T)
            energies = [] if rdelta is None else [self._energy(X, rdelta)]
        else:
            X = check_initial(initial, self.mesh.V.shape)
            path = "initial"
            energies = []
        rounds = self.iterations if initial is None else max(self.iterations, 1)
        P = np.empty((self.mesh.n_vertices, 3, 3))
        for _ in range(rounds):
            sc = self._scatter
            fit_rotations_sparse(sc.indptr, sc.indices, sc.data, np.ascontiguousarray(X), P)
            # R_i = P_i^T maps rest spokes onto deformed ones
            rdelta = np.einsum("nji,nj->ni", P, self._delta)
            X = V + self._quad.solve(T - self._rest_points, self._LtW @ (rdelta - self._delta))
            energies.append(self._energy(X, rdelta))
        self._info = {"path": path, "energies": energies, "iterations": rounds}
        return X


def uniform_laplacian(F: np.ndarray, n: int) -> sp.csr_matrix:
    """``L = I - D^-1 A (n,n)``: each vertex minus the mean of its mesh neighbours (``A`` adjacency)."""
    i = np.concatenate([F[:, 0], F[:, 1], F[:, 2], F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0], F[:, 0], F[:, 1], F[:, 2]])
    A = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    A.data[:] = 1.0
    deg = np.asarray(A.sum(axis=1)).ravel()
    if (deg == 0).any():
        raise DeformError(f"vertex {int(np.flatnonzero(deg == 0)[0])} is in no face; clean the mesh first")
    return sp.csr_matrix(sp.eye(n) - sp.diags(1.0 / deg) @ A)

