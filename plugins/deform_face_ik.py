"""Face IK: drag a few points of a morphable-model face and solve for the model's coefficients.

The mesh is an instance of a linear morphable model, ``x(c) = mean + B c`` with ``B (3N,d)``
(identity basis and expression basis, scaled so that coefficients are in standard deviations).
Dragging handle points ``S x`` (vertices or surface points) to targets ``t`` solves the MAP
estimate under the model's prior ``c ~ N(0, I)`` and Gaussian handle noise of deviation ``sigma``:

    min_c  sum_i (w_i / sigma^2) ||S_i (mean + B c) - t_i||^2 + ||c - c_center||^2
    s.t.   lo <= c_j <= hi   for the bounded (blendshape) expression weights,

the inverse-kinematics view of a morphable model (as in Blanz and Vetter, "A morphable model for the
synthesis of 3D faces", SIGGRAPH 1999, section 5, where a user's feature constraints are met by
the most probable face). ``c_center`` is 0 (the model's prior) or, with ``relative=True``, the
mesh's current coefficients. The face therefore stays a plausible face: targets the model cannot
reach are met only approximately, so the plugin declares ``approximate_handles``.

Everything that does not depend on the targets is done in ``prepare``: the handle rows of the
basis, the ``d x d`` normal matrix and its inverse, and the target-to-vertex map
``G = B A^-1 S^T W / sigma^2`` (when the handles are few), so that an unbounded ``solve`` is two
matrix-vector products. Bounded weights are handled in the reduced space of the bounded
coefficients (at most a handful), by a primal active-set method on a ``q x q`` problem whose
result moves the unbounded solution along ``B A^-1 E_J``; it is exact, and checked against
``scipy.optimize.lsq_linear`` in the tests.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from igl_face.deform import Deformer, PreparedDeformation, check_inputs
from igl_face.deform.handles import Handles
from igl_face.errors import DeformError
from igl_face.fitting.solvers import bounded_least_squares, spd_solve
from igl_face.mesh import Mesh
from igl_face.plugin import Param
from igl_face.threads import single_blas_thread


class FaceIK(Deformer):
    """Face IK: solve morphable-model coefficients that bring dragged points to their targets.

    Parameters
    ----------
    sigma : the handle noise in model units (mm for the Surrey Face Model): how far a handle may
        stay from its target for the price of one standard deviation of the prior. 1 mm is about
        the precision of a drag on a face 150 mm across; smaller values follow the handles more
        closely, larger ones keep the face closer to the prior's centre.
    identity : solve the identity coefficients (otherwise they keep the mesh's values).
    expression : solve the expression coefficients (otherwise they keep the mesh's values).
    relative : centre the prior on the mesh's current coefficients (the default: editing a fitted
        face, regions without handles keep their shape; a 5 mm drag of one mouth corner moves the
        face by at most 5 mm) instead of the model mean (``False``: the prior pulls the whole face
        towards the mean as well, which on a fitted face moves far regions too).

    Blendshape weights, which the model gives no Gaussian prior, get the same unit penalty (a full
    expression costs as much as one standard deviation of identity), which keeps the problem
    well-posed when the handles do not see an expression; they are kept within their bounds.
    """

    name: ClassVar[str] = "face-ik"
    schema: ClassVar[dict[str, Param]] = {
        "sigma": Param(float, "handle noise in model units (mm for the SFM): smaller follows the handles "
                       "more closely", low=0.0, low_open=True),
        "identity": Param(bool, "solve the identity coefficients (otherwise keep the mesh's)"),
        "expression": Param(bool, "solve the expression coefficients (otherwise keep the mesh's)"),
        "relative": Param(bool, "centre the prior on the mesh's coefficients, so untouched parts of a "
                          "fitted face stay still (false: on the model mean)"),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset(
        {"needs_model", "surface_handles", "soft_handles", "approximate_handles"}
    )

    def handle_tolerance(self, mesh: Mesh) -> float:
        """Face IK's declared handle tolerance: ``max(3 sigma, 0.025 diagonal)``.

        Each handle is a measurement with Gaussian noise of deviation ``sigma``, so a handle within
        ``3 sigma`` of its target is met by the method's own account; and a model whose span does
        not hold the drag exactly leaves a residual of its reach (about 1% of the diagonal for a
        smile on the Surrey Face Model), allowed up to 2.5% of the diagonal. A comparison judges
        Face IK's approximate handles against this; farther is a miss.
        """
        return max(3.0 * float(self.sigma), 0.025 * mesh.bbox_diagonal)

    def __init__(
        self,
        *,
        sigma: float = 1.0,
        identity: bool = True,
        expression: bool = True,
        relative: bool = True,
    ) -> None:
        self.sigma = sigma
        self.identity = identity
        self.expression = expression
        self.relative = relative

    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedFaceIK:
        return PreparedFaceIK(self, mesh, handles)


class PreparedFaceIK(PreparedDeformation):
    """Face IK bound to one model instance and handle set."""

    def __init__(self, params: FaceIK, mesh: Mesh, handles: Handles) -> None:
        check_inputs("face-ik", mesh, handles)
        inst = mesh.instance
        if inst is None:
            raise DeformError(
                "face-ik needs a mesh that is a morphable-model instance (e.g. igl_face.fit(...).mesh "
                "or model.mesh()); this mesh has none"
            )
        try:
            sigma = float(params.sigma)
        except (TypeError, ValueError):
            sigma = float("nan")
        if isinstance(params.sigma, bool) or not (np.isfinite(sigma) and sigma > 0):
            raise DeformError(f"face-ik: sigma must be a positive number, got {params.sigma!r}")
        for flag in ("identity", "expression", "relative"):
            if not isinstance(getattr(params, flag), (bool, np.bool_)):
                raise DeformError(f"face-ik: {flag} must be True or False, got {getattr(params, flag)!r}")
        if not (params.identity or params.expression):
            raise DeformError("face-ik: identity=False and expression=False leave nothing to solve")
        model = inst.model
        n, p, q = model.n_vertices, model.n_identity, model.n_expression
        same_faces = mesh.F.shape == model.faces.shape and np.array_equal(mesh.F, model.faces)
        if mesh.n_vertices != n or not same_faces:
            raise DeformError(
                f"face-ik: the mesh ({mesh.n_vertices} vertices) does not have the connectivity of its "
                f"model '{model.name}' ({n} vertices)"
            )
        Vi = inst.vertices
        dev = float(np.abs(Vi - mesh.V).max())
        if dev > 1e-6 * max(mesh.bbox_diagonal, 1e-300):
            raise DeformError(
                f"face-ik: the mesh's vertices differ from its model instance by up to {dev:.3g}; "
                "it was edited after being made, so its coefficients no longer describe it"
            )
        handles.check(n)
        self.mesh, self.handles = mesh, handles
        self.model = model

        Bfull = np.hstack([model.identity_basis, model.expression_basis])  # (3N, p+q)
        c0 = np.concatenate([inst.identity, inst.expression])
        free = np.zeros(p + q, bool)
        free[:p] = bool(params.identity)
        free[p:] = bool(params.expression)
        self._free = np.flatnonzero(free).astype(np.int64)
        fixed = np.where(free, 0.0, c0)
        B = Bfull if free.all() else np.ascontiguousarray(Bfull[:, self._free])
        d = B.shape[1]
        if d == 0:
            raise DeformError(f"face-ik: model '{model.name}' has no coefficients to solve")
        base = model.mean.ravel() + (Bfull @ fixed if fixed.any() else 0.0)  # (3N,)

        k = handles.k
        H = _handle_rows(B, handles)  # (3k, d)
        self._h0 = _handle_rows(base[:, None], handles)[:, 0]  # (3k,)
        w = np.ones(k) if handles.weights is None else np.asarray(handles.weights, np.float64)
        wrow = np.repeat(w, 3) / sigma**2
        center = c0[self._free] if params.relative else np.zeros(d)
        bounds = np.vstack([np.tile([-np.inf, np.inf], (p, 1)), model.expression_bounds])[self._free]
        J = np.flatnonzero(np.isfinite(bounds).any(axis=1)).astype(np.int64)
        self._J, self._lo, self._hi = J, bounds[J, 0].copy(), bounds[J, 1].copy()
        with single_blas_thread():  # small dense algebra: one BLAS thread is far faster
            A = H.T @ (H * wrow[:, None]) + np.eye(d)
            P = spd_solve(A, np.eye(d))  # A = H^T W H + I: positive definite
            if not np.isfinite(P).all():
                raise DeformError("face-ik: the normal matrix cannot be inverted (non-finite entries)")
            P = 0.5 * (P + P.T)
            self._M = np.ascontiguousarray(P @ (H.T * wrow[None, :]))  # (d, 3k)
            self._c_off = P @ center
            self._PJ = np.ascontiguousarray(P[:, J])
            self._Q = np.eye(0)
            if J.size:
                self._Q = np.linalg.inv(P[np.ix_(J, J)])
                self._Q = np.ascontiguousarray(0.5 * (self._Q + self._Q.T))
        self._c0, self._fixed, self._p = c0, fixed, p
        # Few handles: map targets (and bound multipliers) straight to vertices, with 3k + |J|
        # columns instead of d: the solve is bound by reading this matrix.
        self._G = None
        self._nv = 0
        if 3 * k + J.size < d:
            self._G = np.ascontiguousarray(B @ np.hstack([self._M, self._PJ]))
            self._nv = 3 * k + J.size
        self._B = B
        self._base = base
        self._Vbase = base + B @ self._c_off if self._c_off.any() else base
        self._H = np.ascontiguousarray(H)
        self._info: dict[str, Any] = {}

    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        t = self.handles.check_targets(targets)
        r = t.ravel() - self._h0
        full = self._fixed.copy()
        v = np.empty(self._nv)
        n_active, err = _solve_coefficients(self._M, self._c_off, self._H, r, self._J, self._lo,
                                            self._hi, self._Q, self._PJ, self._free, full, v)
        if self._G is not None:
            flat = self._G @ v
            flat += self._Vbase
        else:
            flat = self._B @ full[self._free]
            flat += self._base
        self._info = {
            "identity": full[: self._p],
            "expression": full[self._p :],
            "handle_error": err,
            "active_bounds": n_active,
        }
        return flat.reshape(-1, 3)

    def instance(self) -> Any:
        """The ``ModelInstance`` of the last solve (``None`` before the first)."""
        if not self._info:
            return None
        return self.model.instance(self._info["identity"], self._info["expression"])


def _handle_rows(B: np.ndarray, handles: Handles) -> np.ndarray:
    """``(3k, d)``: the rows ``S B`` giving each handle point's coordinates from ``B (3N, d)``."""
    d = B.shape[1]
    Bv = B.reshape(-1, 3, d)[handles.vertex_ids]  # (k, 3 corners, 3 coords, d)
    return np.einsum("kj,kjcd->kcd", handles.bary, Bv).reshape(-1, d)


def _solve_coefficients(M: np.ndarray, c_off: np.ndarray, H: np.ndarray, r: np.ndarray, J: np.ndarray,
                        lo: np.ndarray, hi: np.ndarray, Q: np.ndarray, PJ: np.ndarray, free: np.ndarray,
                        full: np.ndarray, v: np.ndarray) -> tuple[int, float]:
    """The MAP coefficients for handle residuals ``r (3k,)``, written into ``full`` at ``free``, and
    ``v = [r, bound multipliers]`` that ``G`` maps to vertices; returns (active bounds, largest
    handle error).

    The unconstrained minimiser ``c = M r + c_off``; where it leaves the bounds of the bounded
    coefficients ``J``, their values ``y`` minimise ``(y - c_J)^T Q (y - c_J) / 2`` over the box
    (``Q`` the inverse of the posterior covariance block: the exact bounded MAP for this quadratic),
    and the others follow through ``PJ``.
    """
    c = M @ r + c_off
    delta = np.zeros(J.size)
    active = 0
    if J.size:
        y0 = c[J]
        if ((y0 < lo) | (y0 > hi)).any():
            y = bounded_least_squares(Q, Q @ y0, lo, hi, np.clip(y0, lo, hi))
            delta = Q @ (y - y0)
            c = c + PJ @ delta
            c[J] = y
            active = int(((y <= lo) | (y >= hi)).sum())
    full[free] = c
    if v.size:
        v[: r.size] = r
        v[r.size:] = delta
    res = (H @ c - r).reshape(-1, 3)
    return active, float(np.sqrt((res * res).sum(1)).max()) if res.size else 0.0
