"""Joint refinement of cameras and coefficients by damped Gauss-Newton (Levenberg-Marquardt).

A weak-perspective camera cannot tell face size from camera scale, so camera and shape are
coupled through the prior alone, and alternating them one at a time converges slowly. Solving
all of them together converges in a few steps from a linear start. The energy is the fitter's
MAP energy (``igl_face.fitting.stages``) over every view at once: one identity, and per view a camera
and an expression. Cameras enter through their parameterisation (``CameraModel`` in
``igl_face.fitting.camera``: local parameters, projection Jacobians, update, own prior), so any
camera plugin is refined without this stage knowing it; one scaled orthographic view (``fit``'s
usual case, and every face of ``fit_batch``) takes the compiled loop of
``igl_face.fitting.gn_kernel`` with the same iteration. Bounded expression weights are handled by
a projected step over the free variables.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from igl_face.errors import FitError
from igl_face.fitting.batch_algebra import NotVectorisable
from igl_face.fitting.batch_refine import gauss_newton_batch
from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.camera import Camera
from igl_face.fitting.solvers import bounded_least_squares, levenberg_marquardt, spd_solve
from igl_face.fitting.stages import RefineStage
from igl_face.fitting.state import DEFAULT_NOISE, NOISE_SCHEMA, FitState, fit_cache, noise_pixels
from igl_face.plugin import Param


def _bounded_step(H: np.ndarray, g: np.ndarray, nu: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Minimise ``d.H.d / 2 + g.d`` with ``lo <= d[nu:] <= hi``: the first ``nu`` (unbounded)
    entries are eliminated by one Cholesky solve and the rest solved by the active set on their
    Schur complement."""
    Huu = H[:nu, :nu]
    Hue = H[:nu, nu:]
    X = spd_solve(Huu, np.column_stack([g[:nu], Hue]))
    x0, XC = X[:, 0], X[:, 1:]
    S = H[nu:, nu:] - Hue.T @ XC
    r = g[nu:] - Hue.T @ x0
    db = bounded_least_squares(S, -r, lo, hi, np.zeros(r.size))
    return np.concatenate([-x0 - XC @ db, db])


class _View:
    """One view's fixed data and its current camera and expression."""

    __slots__ = ("B", "E", "L", "cam", "e", "mean", "npose", "sigma", "state", "ww")

    def __init__(self, state: FitState, sigma: float) -> None:
        cache = fit_cache(state.model)
        idx = state.active
        rows = cache.row_of[state.correspondences[idx]]
        self.state = state
        self.sigma = sigma
        self.mean, self.B, self.E = cache.mean[rows], cache.identity[rows], cache.expression[rows]
        self.L = state.landmarks[idx]
        self.ww = state.weights[idx] / sigma**2
        self.cam = state.camera
        self.npose = self.cam.n_params
        self.e = state.expression

    def points(self, a: np.ndarray) -> np.ndarray:
        """Model points ``P (k,3)`` of the landmarks for identity ``a`` and this view's expression."""
        P = self.mean + self.B @ a
        if self.e.size:
            P = P + self.E @ self.e
        return P

    def energy(self, a: np.ndarray, lam: float) -> float:
        """This view's data term, expression prior and camera prior."""
        r = self.cam.project(self.points(a)) - self.L
        pr, _ = self.cam.prior_residuals()
        return float(self.ww @ (r * r).sum(1)) + lam * float(self.e @ self.e) + float(pr @ pr)


class GaussNewton(RefineStage):
    """Joint Gauss-Newton refinement of cameras, identity and expressions under the prior."""

    name = "gauss-newton"
    schema: ClassVar[dict[str, Param]] = {
        "max_steps": Param(int, "most Gauss-Newton steps per call (0: evaluate only)", low=0, high=1000),
        "tolerance": Param(float, "stop when the relative energy decrease falls below this", low=0.0),
        **NOISE_SCHEMA,
        "blendshape_regularisation": Param(float, "penalty on the blendshape weights", low=0.0),
    }
    capabilities = frozenset({"multi_view", "prior", "joint"})

    def __init__(
        self,
        *,
        max_steps: int = 8,
        tolerance: float = 1e-4,
        noise: float = DEFAULT_NOISE,
        noise_px: float | None = None,
        blendshape_regularisation: float = 1.0,
    ) -> None:
        self.max_steps = max_steps
        self.tolerance = tolerance
        self.noise = noise
        self.noise_px = noise_px
        self.blendshape_regularisation = blendshape_regularisation

    def run(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        cam = states[0].camera
        if len(states) == 1 and isinstance(cam, Camera) and cam.affine is None:
            try:  # one scaled-orthographic view: the compiled loop fit_batch runs, on a batch of one
                return (self._refine_batch(BatchState.from_states(states)).state(0),)
            except NotVectorisable:
                pass
        return self._run_numpy(states)

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once, each face one view (scaled orthographic cameras; affine
        ones take the loop over faces)."""
        if batch.camera is None or batch.camera.affine is not None or batch.camera.objects is not None:
            return super().run_batch(batch)
        try:
            return self._refine_batch(batch)
        except NotVectorisable:
            return super().run_batch(batch)

    def _refine_batch(self, batch: BatchState) -> BatchState:
        return gauss_newton_batch(
            batch, max_steps=self.max_steps, tolerance=self.tolerance, noise=self.noise,
            noise_px=self.noise_px, blendshape_regularisation=self.blendshape_regularisation)

    def _run_numpy(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        """Any number of views with any camera, through the camera's parameterisation
        (``CameraModel``: ``param_jacobian``, ``point_jacobian``, ``updated``, ``prior_residuals``)."""
        model = states[0].model
        cache = fit_cache(model)
        p, q = model.n_identity, model.n_expression
        views = [_View(s, noise_pixels(s, self.noise, self.noise_px)) for s in states]
        lam = 1.0 if model.expression_kind == "pca" else float(self.blendshape_regularisation)
        lo, hi = model.expression_bounds[:, 0], model.expression_bounds[:, 1]
        bounded = bool(np.isfinite(model.expression_bounds).any())
        offsets = np.cumsum([p] + [v.npose + q for v in views])
        n = int(offsets[-1])
        prior = np.zeros(n)
        prior[:p] = 1.0
        for o, v in zip(offsets[:-1], views, strict=False):
            prior[o + v.npose : o + v.npose + q] = lam

        expr_idx = np.concatenate([np.arange(o + v.npose, o + v.npose + q)
                                   for o, v in zip(offsets[:-1], views, strict=False)]).astype(np.int64)
        free_idx = np.setdiff1d(np.arange(n), expr_idx)

        def energy_of(a: np.ndarray) -> float:
            return float(a @ a) + sum(v.energy(a, lam) for v in views)

        def normal_equations(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            H = np.zeros((n, n))
            g = np.zeros(n)
            g[:p] = a
            for o, v in zip(offsets[:-1], views, strict=False):
                P = v.points(a)
                cam = v.cam
                r = cam.project(P) - v.L
                k, m, npose = P.shape[0], v.npose + q, v.npose
                Jr = np.zeros((k, 2, m))
                Jr[:, :, :npose] = cam.param_jacobian(P)
                rw = r * v.ww[:, None]
                if cam.is_affine:  # one matrix for every point: the memoised Gram of the identity
                    M = cam.matrix
                    if q:
                        Jr[:, :, npose:] = np.matmul(M, v.E)
                    Jw = Jr * v.ww[:, None, None]
                    H[:p, :p] += cache.identity_hessian(v.state, M, v.sigma)
                    Hx = np.tensordot(v.B, np.einsum("ra,krm->kam", M, Jw), ((0, 1), (0, 1)))
                    g[:p] += np.tensordot(v.B, rw @ M, ((0, 1), (0, 1)))
                else:
                    Jpt = cam.point_jacobian(P)
                    if q:
                        Jr[:, :, npose:] = np.matmul(Jpt, v.E)
                    Jw = Jr * v.ww[:, None, None]
                    JB = np.matmul(Jpt, v.B)
                    H[:p, :p] += np.einsum("krp,krs->ps", JB * v.ww[:, None, None], JB)
                    Hx = np.einsum("krp,krm->pm", JB, Jw)
                    g[:p] += np.einsum("krp,kr->p", JB, rw)
                sl = slice(o, o + m)
                H[:p, sl] = Hx
                H[sl, :p] = Hx.T
                H[sl, sl] = np.einsum("krm,krn->mn", Jw, Jr)
                g[sl] = np.einsum("krm,kr->m", Jr, rw)
                pr, pJ = cam.prior_residuals()
                if pr.size:
                    H[o : o + npose, o : o + npose] += pJ.T @ pJ
                    g[o : o + npose] += pJ.T @ pr
                if q:
                    g[o + npose : o + m] += lam * v.e
            H[np.diag_indices(n)] += prior
            return H, g

        cur = [states[0].identity.copy()]
        lin: list = []  # the normal equations at the current point, once made
        saved: list = []

        def propose(mu: float) -> float:
            if not lin:
                lin.extend(normal_equations(cur[0]))
            H, g = lin
            Hd = H.copy()
            Hd[np.diag_indices(n)] += mu * (np.diag(H) + 1e-9)
            if bounded and q:
                # the unbounded unknowns (identity, cameras) first: eliminated by one Cholesky solve,
                # the active set then runs on the expression weights alone (their Schur complement)
                perm = np.concatenate([free_idx, expr_idx])
                dlo = np.concatenate([lo - v.e for v in views])
                dhi = np.concatenate([hi - v.e for v in views])
                dp = _bounded_step(Hd[np.ix_(perm, perm)], g[perm], free_idx.size, dlo, dhi)
                d = np.empty(n)
                d[perm] = dp
            else:
                d = -np.linalg.solve(Hd, g)
            saved[:] = [(v.cam, v.e) for v in views]
            a = cur[0] + d[:p]
            cur.append(a)
            try:
                for o, v in zip(offsets[:-1], views, strict=False):
                    v.cam = v.cam.updated(d[o : o + v.npose])
                    if q:
                        v.e = np.clip(v.e + d[o + v.npose : o + v.npose + q], lo, hi)
                return energy_of(a)
            except FitError:  # the step left a camera invalid (a point behind a pinhole camera)
                return math.inf

        def accept() -> None:
            cur[:] = [cur[-1]]
            lin.clear()

        def reject() -> None:
            cur[:] = [cur[0]]
            for v, (cam, e) in zip(views, saved, strict=False):
                v.cam, v.e = cam, e

        energy, steps, done = levenberg_marquardt(energy_of(cur[0]), propose, accept, self.max_steps,
                                                  self.tolerance, reject)
        a = cur[0]
        out = []
        for st, v in zip(states, views, strict=False):
            diag = {**st.diagnostics, "refine_steps": steps, "energy": energy,
                "refine_converged": bool(done)}
            out.append(st.replace(camera=v.cam, identity=a, expression=v.e, diagnostics=diag))
        return tuple(out)
