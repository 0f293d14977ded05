"""Scaled orthographic (weak-perspective) camera from 3D-2D correspondences.

A linear least-squares fit of the affine camera ``x = A p + t`` on normalised points, followed by
the nearest scaled rotation of ``A`` (by SVD) and the least-squares scale and translation for that
rotation: the "Gold Standard" affine camera algorithm of Hartley and Zisserman (Multiple View
Geometry, 2nd ed., Alg. 7.2) with the orthogonality constraint imposed afterwards.
"""

from __future__ import annotations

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
    r = np.sqrt(w)[:, None]
    X, *_ = np.linalg.lstsq(r * (Pn / sp), r * (Ln / sl), rcond=None)
    A = (sl / sp) * X.T
    if not np.isfinite(A).all():
        raise FitError("camera: the correspondences do not determine a camera")
    return A, lc - A @ pc


def nearest_scaled_rotation(A: np.ndarray) -> tuple[float, np.ndarray]:
    """``(s, R (3,3))`` with ``s * FLIP @ R[:2]`` nearest to ``A (2,3)`` (SVD of ``FLIP @ A``)."""
    U, S, Vt = np.linalg.svd(FLIP @ A, full_matrices=False)
    R2 = U @ Vt
    a, b = R2
    R = np.array([a, b, [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]])
    return float(S.mean()), R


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
