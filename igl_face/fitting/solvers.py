"""Small dense solvers of the fitter stages: bounded least squares (an active-set method) and SPD solves.

``coefficient_system`` forms the normal equations of one coefficient block (identity or expression)
of the MAP energy for fixed cameras, which the stages then solve with these.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg.lapack import dposv as _posv

from igl_face.fitting.state import FitState, fit_cache


def bounded_least_squares(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray | None = None
) -> np.ndarray:
    """Minimise ``x.H.x / 2 - g.x`` subject to ``lo <= x <= hi`` (primal active set).

    Parameters
    ----------
    H : (q,q) float64 symmetric positive definite, g : (q,) float64
    lo, hi : (q,) float64 bounds (may be infinite), x0 : (q,) start (clipped to the bounds) or None

    Returns ``x : (q,) float64``, exact: active entries equal their bound. The one bounded solver
    of the project (the fitter's expression stages and refinement, Face IK's bounded blendshapes):
    the problems have a few dozen variables at most, so the iterations run compiled, in
    ``dense_kernels.active_set``, which the compiled Gauss-Newton loop calls too (Nocedal and
    Wright, "Numerical Optimization", 2nd ed., algorithm 16.3, for bounds).
    """
    if g.size == 0:
        return np.zeros(0)
    if not (np.isfinite(lo).any() or np.isfinite(hi).any()):
        return spd_solve(np.ascontiguousarray(H, np.float64), np.ascontiguousarray(g, np.float64))
    from igl_face.fitting.dense_kernels import active_set

    def f64(v: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(v, np.float64)

    x = np.clip(np.zeros(g.size) if x0 is None else f64(x0), lo, hi)
    return active_set(f64(H), f64(g), f64(lo), f64(hi), f64(x))


def spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a small symmetric positive definite ``A (n,n)``, ``b (n,)`` or ``(n,m)``
    (LAPACK ``posv``, with little call overhead; LU when ``A`` is not positive definite)."""
    _, x, info = _posv(A, b)
    if info != 0:
        return np.linalg.solve(A, b)
    return x


def levenberg_marquardt(
    energy: float,
    propose: Callable[[float], float],
    accept: Callable[[], None],
    max_steps: int,
    tolerance: float,
    reject: Callable[[], None] | None = None,
) -> tuple[float, int, bool]:
    """The Levenberg-Marquardt loop: damping, acceptance and stopping, for any Gauss-Newton step.

    ``propose(mu)`` makes the step from the current point with the normal equations damped by
    ``mu`` (``H + mu diag(H)``) and returns its energy (``inf`` when the step leaves the domain);
    ``accept()`` moves to the proposed point, ``reject()`` (if given) drops it. A step that lowers
    the energy is taken and the damping relaxed (to none below 1e-6); one that does not is dropped
    and the damping raised (from 1e-3, tenfold, up to 1e6). Stops after ``max_steps`` proposals,
    when the damping runs out, or when an accepted step lowers the energy by at most ``tolerance``
    of it (converged).

    Returns ``(energy, steps, converged)``.
    """
    mu = 0.0
    steps = 0
    done = False
    for _ in range(max_steps):
        steps += 1
        new_energy = propose(mu)
        if new_energy <= energy:
            done = energy - new_energy <= tolerance * energy
            energy = new_energy
            accept()
            mu = mu / 10.0 if mu > 1e-6 else 0.0
            if done:
                break
        else:
            if reject is not None:
                reject()
            mu = 1e-3 if mu == 0.0 else mu * 10.0
            if mu > 1e6:
                break
    return energy, steps, done


def coefficient_system(state: FitState, block: str, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations of one coefficient block with everything else fixed.

    For ``block`` ``"identity"`` (``x = a``) or ``"expression"`` (``x = e``), the data term
    ``sum_i w_i ||M (m0_i + B_i x) + t - l_i||^2 / sigma^2`` equals ``x.H.x - 2 g.x + const``,
    where ``m0`` is the shape without that block and ``M, t`` the camera. Returns ``H (n,n)`` and
    ``g (n,)``; the caller adds its prior.
    """
    cache = fit_cache(state.model)
    idx = state.active
    rows = cache.row_of[state.correspondences[idx]]
    if block == "identity":
        B = cache.identity[rows]
        base = cache.mean[rows]
        if state.expression.size:
            base = base + cache.expression[rows] @ state.expression
    else:
        B = cache.expression[rows]
        base = cache.mean[rows] + cache.identity[rows] @ state.identity
    cam = state.camera
    if not cam.is_affine:
        return _linearised_system(state, B, base, block, sigma)
    M = cam.matrix
    y = (state.landmarks[idx] - base @ M.T - cam.translation) * (state.weights[idx] / sigma**2)[:, None]
    g = B.reshape(-1, B.shape[2]).T @ (y @ M).ravel()
    if block == "identity":
        return cache.identity_hessian(state, M, sigma), g
    J = np.matmul(M, B) * (np.sqrt(state.weights[idx]) / sigma)[:, None, None]
    J = J.reshape(-1, J.shape[2])
    return J.T @ J, g


def _linearised_system(state: FitState, B: np.ndarray, base: np.ndarray, block: str,
                       sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """``coefficient_system`` for a camera that is not affine (a pinhole camera): its projection
    linearised at the current points, per point (one Gauss-Newton step of the block)."""
    x0 = state.identity if block == "identity" else state.expression
    k = B.shape[0]
    P0 = base + (B.reshape(3 * k, -1) @ x0).reshape(k, 3)
    cam = state.camera
    J = np.matmul(cam.point_jacobian(P0), B)  # (k,2,n)
    y = state.landmarks[state.active] - cam.project(P0) + np.einsum("krn,n->kr", J, x0)
    w = state.weights[state.active] / sigma**2
    Jw = J * w[:, None, None]
    return np.einsum("krn,krm->nm", Jw, J), np.einsum("krn,kr->n", Jw, y)
