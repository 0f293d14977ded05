"""Joint refinement of cameras and coefficients by damped Gauss-Newton (Levenberg-Marquardt).

A weak-perspective camera cannot tell face size from camera scale, so camera and shape are
coupled through the prior alone, and alternating them one at a time converges slowly. Solving
all of them together converges in a few steps from a linear start. The energy is the fitter's
MAP energy (``igl_face.fitting.stages``) over every view at once: one identity, and per view a camera
(rotation as a left-multiplied rotation vector, log-scale and translation; or the six entries of
an affine matrix and translation) and an expression. Bounded expression weights are handled by
a projected step over the free variables.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from igl_face.fitting.camera import Camera, nearest_scaled_rotation
from igl_face.fitting.solvers import bounded_least_squares, spd_solve
from igl_face.fitting.stages import RefineStage
from igl_face.fitting.state import DEFAULT_NOISE, NOISE_SCHEMA, FitState, fit_cache, noise_pixels
from igl_face.mesh.transform import rotation_vector_matrix
from igl_face.plugin import Param

_FLIP_ROW = np.array([1.0, -1.0])
_FLIP_COL = _FLIP_ROW[:, None]
_ROT_JAC = np.array([[0, 0, 0, 0, 0, -1], [0, 0, -1, 0, 0, 0], [0, 1, 0, 1, 0, 0]], dtype=np.float64)
"""``(3,6)``: the image Jacobian of ``s R p`` under a left rotation vector, per point, from
``s R p`` (rows x and y, with the image y flip)."""


def _bounded_step(H: np.ndarray, g: np.ndarray, nu: int, lo: np.ndarray, hi: np.ndarray,
                  bounded: bool) -> np.ndarray:
    """Minimise ``d.H.d / 2 + g.d`` with ``lo <= d[nu:] <= hi``: the first ``nu`` (unbounded)
    entries are eliminated by one Cholesky solve and the rest solved by the active set on their
    Schur complement."""
    if not bounded:
        return -spd_solve(H, g)
    Huu = H[:nu, :nu]
    Hue = H[:nu, nu:]
    X = spd_solve(Huu, np.column_stack([g[:nu], Hue]))
    x0, XC = X[:, 0], X[:, 1:]
    S = H[nu:, nu:] - Hue.T @ XC
    r = g[nu:] - Hue.T @ x0
    db = bounded_least_squares(S, -r, lo, hi, np.zeros(r.size))
    return np.concatenate([-x0 - XC @ db, db])


class _View:
    """One view's fixed data and current parameters."""

    __slots__ = ("B", "E", "L", "R", "affine", "cam", "e", "mean", "npose", "s", "sigma", "state", "t", "ww")

    def __init__(self, state: FitState, sigma: float) -> None:
        cache = fit_cache(state.model)
        idx = state.active
        rows = cache.row_of[state.correspondences[idx]]
        self.state = state
        self.sigma = sigma
        self.mean, self.B, self.E = cache.mean[rows], cache.identity[rows], cache.expression[rows]
        self.L = state.landmarks[idx]
        self.ww = state.weights[idx] / sigma**2
        cam = state.camera
        self.affine = cam.affine is not None
        self.npose = 8 if self.affine else 6
        self.R, self.s, self.t = cam.rotation, cam.scale, cam.translation
        self.cam = cam.affine if self.affine else None
        self.e = state.expression

    def residuals(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Model points ``P (k,3)``, camera matrix ``M (2,3)``, projections and residuals ``(k,2)``."""
        P = self.mean + self.B @ a
        if self.e.size:
            P = P + self.E @ self.e
        M = self.cam if self.affine else self.s * np.array([self.R[0], -self.R[1]])
        proj = P @ M.T + self.t
        return P, M, proj, proj - self.L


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
        if len(states) == 1 and states[0].camera.affine is None:
            return (self._run_single(states[0]),)
        return self._run_numpy(states)

    def _run_single(self, st: FitState) -> FitState:
        """One scaled-orthographic view: the same iteration as ``_run_numpy`` with the coefficient
        block of the normal equations from the memoised Gram tensor and the bounded expression
        step by a Schur complement, in few numpy calls (a fit's algebra is small, so the number of
        calls sets its time)."""
        model = st.model
        cache = fit_cache(model)
        sigma = noise_pixels(st, self.noise, self.noise_px)
        p, q = model.n_identity, model.n_expression
        c = p + q
        idx, rows, outline = cache.split_rows(st)
        k = rows.size
        w = st.weights[idx]
        ww = w / sigma**2
        fixed = ~outline
        C = cache.coefficients[rows]
        Cf = C.reshape(3 * k, c)
        mean = cache.mean[rows].ravel()
        L = st.landmarks[idx]
        Gv = cache.coefficient_gram(rows[fixed], w[fixed]) / sigma**2
        Co = C[outline]
        so = np.sqrt(ww[outline])[:, None, None]
        lam = 1.0 if model.expression_kind == "pca" else float(self.blendshape_regularisation)
        prior = np.concatenate([np.ones(p), np.full(q, lam)])
        lo, hi = model.expression_bounds[:, 0], model.expression_bounds[:, 1]
        bounded = bool(q and np.isfinite(model.expression_bounds).any())
        cam = st.camera
        R, s, t = cam.rotation, cam.scale, cam.translation
        x = np.concatenate([st.identity, st.expression]).astype(np.float64)
        Jp = np.zeros((k, 2, 6))
        Jp[:, 0, 4] = 1.0
        Jp[:, 1, 5] = 1.0
        n = c + 6
        p6 = p + 6

        def residual(x: np.ndarray, R: np.ndarray, s: float, t: np.ndarray) -> tuple:
            P = (mean + Cf @ x).reshape(k, 3)
            sq = s * (P @ R.T)
            proj = sq[:, :2] * _FLIP_ROW + t
            return sq, proj, proj - L

        def energy_of(r: np.ndarray, x: np.ndarray) -> float:
            return float(ww @ (r * r).sum(1) + (prior * x) @ x)

        sq, proj, r = residual(x, R, s, t)
        energy = energy_of(r, x)
        mu = 0.0
        steps = 0
        done = False
        need = True
        H = np.empty((n, n))
        g = np.empty(n)
        for _ in range(self.max_steps):
            steps += 1
            if need:
                M = s * (R[:2] * _FLIP_COL)
                Hcc = ((M.T @ M).ravel() @ Gv).reshape(c, c)
                if Co.size:
                    Jo = (np.matmul(M, Co) * so).reshape(-1, c)
                    Hcc += Jo.T @ Jo
                Jp[:, :, :3] = (sq @ _ROT_JAC).reshape(k, 2, 3)
                Jp[:, :, 3] = proj - t
                Jw = Jp * ww[:, None, None]
                rw = r * ww[:, None]
                Jf = Jp.reshape(2 * k, 6)
                Hcc.flat[:: c + 1] += prior
                Hcp = Cf.T @ np.matmul(M.T, Jw).reshape(3 * k, 6)
                # unknowns ordered [identity, pose, expression]: the unbounded ones first
                H[:p, :p] = Hcc[:p, :p]
                H[:p, p6:] = Hcc[:p, p:]
                H[p6:, p6:] = Hcc[p:, p:]
                H[:p, p:p6] = Hcp[:p]
                H[p6:, p:p6] = Hcp[p:]
                H[p:p6, p:p6] = Jw.reshape(2 * k, 6).T @ Jf
                H[p:, :p] = H[:p, p:].T
                H[p:p6, p6:] = H[p6:, p:p6].T
                gc = Cf.T @ (rw @ M).ravel() + prior * x
                g[:p] = gc[:p]
                g[p6:] = gc[p:]
                g[p:p6] = Jf.T @ rw.ravel()
                need = False
            Hd = H
            if mu > 0.0:
                Hd = H.copy()
                Hd.flat[:: n + 1] += mu * (H.diagonal() + 1e-9)
            d = _bounded_step(Hd, g, p6, lo - x[p:], hi - x[p:], bounded)
            x1 = np.concatenate([x[:p] + d[:p], np.clip(x[p:] + d[p6:], lo, hi)])
            dw = d[p:p6].tolist()
            R1 = rotation_vector_matrix(dw[:3]) @ R
            s1 = s * math.exp(dw[3])
            t1 = t + d[p + 4 : p6]
            sq1, proj1, r1 = residual(x1, R1, s1, t1)
            new_energy = energy_of(r1, x1)
            if new_energy <= energy:
                done = energy - new_energy <= self.tolerance * energy
                x, R, s, t, sq, proj, r = x1, R1, s1, t1, sq1, proj1, r1
                energy = new_energy
                mu = mu / 10.0 if mu > 1e-6 else 0.0
                need = True
                if done:
                    break
            else:
                mu = 1e-3 if mu == 0.0 else mu * 10.0
                if mu > 1e6:
                    break
        diag = {**st.diagnostics, "refine_steps": steps, "energy": energy,
                "refine_converged": bool(done)}
        return st.replace(camera=Camera(s, R, t), identity=x[:p], expression=x[p:], diagnostics=diag)

    def _run_numpy(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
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

        def energy_of(a: np.ndarray) -> float:
            E = float(a @ a)
            for v in views:
                r = v.residuals(a)[3]
                E += float(v.ww @ (r * r).sum(1)) + lam * float(v.e @ v.e)
            return E

        def normal_equations(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            H = np.zeros((n, n))
            g = np.zeros(n)
            g[:p] = a
            for o, v in zip(offsets[:-1], views, strict=False):
                P, M, proj, r = v.residuals(a)
                k, m = P.shape[0], v.npose + q
                Jr = np.zeros((k, 2, m))
                if v.affine:
                    Jr[:, 0, 0:3] = P
                    Jr[:, 1, 3:6] = P
                    Jr[:, 0, 6] = 1.0
                    Jr[:, 1, 7] = 1.0
                else:
                    sq = v.s * (P @ v.R.T)
                    Jr[:, 0, 1], Jr[:, 0, 2] = sq[:, 2], -sq[:, 1]
                    Jr[:, 1, 0], Jr[:, 1, 2] = sq[:, 2], -sq[:, 0]
                    Jr[:, :, 3] = proj - v.t
                    Jr[:, 0, 4] = 1.0
                    Jr[:, 1, 5] = 1.0
                if q:
                    Jr[:, :, v.npose :] = np.matmul(M, v.E)
                rw = r * v.ww[:, None]
                Jw = Jr * v.ww[:, None, None]
                sl = slice(o, o + m)
                H[:p, :p] += cache.identity_hessian(v.state, M, v.sigma)
                Hx = np.tensordot(v.B, np.einsum("ra,krm->kam", M, Jw), ((0, 1), (0, 1)))
                H[:p, sl] = Hx
                H[sl, :p] = Hx.T
                H[sl, sl] = np.einsum("krm,krn->mn", Jw, Jr)
                g[:p] += np.tensordot(v.B, rw @ M, ((0, 1), (0, 1)))
                g[sl] = np.einsum("krm,kr->m", Jr, rw)
                if q:
                    g[o + v.npose : o + m] += lam * v.e
            H[np.diag_indices(n)] += prior
            return H, g

        a = states[0].identity.copy()
        energy = energy_of(a)
        mu = 0.0
        steps = 0
        done = False
        H, g = normal_equations(a)
        for _ in range(self.max_steps):
            steps += 1
            Hd = H.copy()
            Hd[np.diag_indices(n)] += mu * (np.diag(H) + 1e-9)
            if bounded and q:
                dlo, dhi = np.full(n, -np.inf), np.full(n, np.inf)
                for o, v in zip(offsets[:-1], views, strict=False):
                    dlo[o + v.npose : o + v.npose + q] = lo - v.e
                    dhi[o + v.npose : o + v.npose + q] = hi - v.e
                d = bounded_least_squares(Hd, -g, dlo, dhi, np.zeros(n))
            else:
                d = -np.linalg.solve(Hd, g)
            saved = (a, [(v.R, v.s, v.t, v.cam, v.e) for v in views])
            a = a + d[:p]
            for o, v in zip(offsets[:-1], views, strict=False):
                dp = d[o : o + v.npose]
                if v.affine:
                    v.cam = v.cam + dp[:6].reshape(2, 3)
                    v.t = v.t + dp[6:8]
                else:
                    v.R = rotation_vector_matrix(dp[:3]) @ v.R
                    v.s = v.s * float(np.exp(dp[3]))
                    v.t = v.t + dp[4:6]
                if q:
                    v.e = np.clip(v.e + d[o + v.npose : o + v.npose + q], lo, hi)
            new_energy = energy_of(a)
            if new_energy <= energy:
                done = energy - new_energy <= self.tolerance * energy
                energy = new_energy
                mu = mu / 10.0 if mu > 1e-6 else 0.0
                if done:
                    break
                H, g = normal_equations(a)
            else:
                a = saved[0]
                for v, (R, s, t, cam, e) in zip(views, saved[1], strict=False):
                    v.R, v.s, v.t, v.cam, v.e = R, s, t, cam, e
                mu = 1e-3 if mu == 0.0 else mu * 10.0
                if mu > 1e6:
                    break
        out = []
        for st, v in zip(states, views, strict=False):
            if v.affine:
                s, R = nearest_scaled_rotation(v.cam)
                cam = Camera(s, R, v.t, affine=v.cam)
            else:
                cam = Camera(v.s, v.R, v.t)
            diag = {**st.diagnostics, "refine_steps": steps, "energy": energy,
                "refine_converged": bool(done)}
            out.append(st.replace(camera=cam, identity=a, expression=v.e, diagnostics=diag))
        return tuple(out)
