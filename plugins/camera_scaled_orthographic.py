"""Scaled orthographic (weak-perspective) camera from 3D-2D correspondences.

A linear least-squares fit of the affine camera ``x = A p + t`` on normalised points, followed by
the nearest scaled rotation of ``A`` (by SVD) and the least-squares scale and translation for that
rotation: the "Gold Standard" affine camera algorithm of Hartley and Zisserman (Multiple View
Geometry, 2nd ed., Alg. 7.2) with the orthogonality constraint imposed afterwards.
"""

from __future__ import annotations

import math

import numpy as np

from igl_face.camera import FLIP, Camera
from igl_face.errors import FitError
from igl_face.stages import CameraStage, FitState, fit_cache


def affine_camera(P: np.ndarray, L: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares affine camera: ``A (2,3)``, ``t (2,)`` minimising ``sum w ||A p + t - l||^2``.

    ``P : (k,3)`` model points, ``L : (k,2)`` pixels, ``w : (k,)`` weights or None; ``k >= 4``.
    The points are centred and scaled to unit RMS size first (Hartley's normalisation).
    """
    w = np.ones(len(P)) if w is None else w
    sw = w / w.sum()
    pc = sw @ P
    lc = sw @ L
    Pn = P - pc
    Ln = L - lc
    sp = np.sqrt(sw @ (Pn * Pn).sum(1)) or 1.0
    sl = np.sqrt(sw @ (Ln * Ln).sum(1)) or 1.0
    Q = Pn / sp
    Qw = Q * w[:, None]
    N = Qw.T @ Q
    ev = np.linalg.eigvalsh(N)
    if ev[0] > 1e-10 * ev[2]:  # normal equations of the normalised points: well conditioned
        X = np.linalg.solve(N, Qw.T @ (Ln / sl))
    else:  # (nearly) coplanar points: the minimum-norm least-squares camera
        r = np.sqrt(w)[:, None]
        X = np.linalg.lstsq(r * Q, r * (Ln / sl), rcond=None)[0]
    A = (sl / sp) * X.T
    if not np.isfinite(A).all():
        raise FitError("camera: the correspondences do not determine a camera")
    return A, lc - A @ pc


def nearest_scaled_rotation(A: np.ndarray) -> tuple[float, np.ndarray]:
    """``(s, R (3,3))`` with ``s * FLIP @ R[:2]`` nearest to ``A (2,3)`` (SVD of ``FLIP @ A``)."""
    B = FLIP @ A
    (p, q), (_, r) = (B @ B.T).tolist()
    det = p * r - q * q
    if det > 1e-12 * (p + r) ** 2:
        # polar factor (B B')^(-1/2) B, with the 2x2 square root in closed form
        sd = math.sqrt(det)
        tau = math.sqrt(p + r + 2.0 * sd)  # = sigma_1 + sigma_2
        k = 1.0 / (sd * tau)
        a, b = k * ((r + sd) * B[0] - q * B[1]), k * ((p + sd) * B[1] - q * B[0])
        S_mean = 0.5 * tau
    else:
        U, S, Vt = np.linalg.svd(B, full_matrices=False)
        a, b = U @ Vt
        S_mean = float(S.mean())
    R = np.array([a, b, [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]])
    return float(S_mean), R


class ScaledOrthographic(CameraStage):
    """Scaled orthographic camera: linear affine fit, then the nearest scaled rotation (SVD)."""

    name = "scaled-orthographic"
    capabilities = frozenset({"rotation"})

    def __init__(self, *, refit_scale: bool = True) -> None:
        self.refit_scale = refit_scale

    def run(self, state: FitState) -> FitState:
        cache = fit_cache(state.model)
        idx = state.active
        rows = cache.row_of[state.correspondences[idx]]
        P = cache.points(rows, state.identity, state.expression)
        L = state.landmarks[idx]
        w = state.weights[idx]
        A, t = affine_camera(P, L, w)
        s, R = nearest_scaled_rotation(A)
        if self.refit_scale:
            sw = w / w.sum()
            pc, lc = sw @ P, sw @ L
            Q = (P - pc) @ (FLIP @ R[:2]).T
            s = max(float(sw @ ((L - lc) * Q).sum(1)) / float(sw @ (Q * Q).sum(1)), 1e-12)
            t = lc - s * (FLIP @ R[:2]) @ pc
        else:
            t = (w @ (L - s * P @ (FLIP @ R[:2]).T)) / w.sum()
        return state.replace(camera=Camera(s, R, t))
