"""Scaled orthographic (weak-perspective) camera from 3D-2D correspondences.

A linear least-squares fit of the affine camera ``x = A p + t`` on normalised points, followed by
the nearest scaled rotation of ``A`` (by SVD) and the least-squares scale and translation for that
rotation: the "Gold Standard" affine camera algorithm of Hartley and Zisserman (Multiple View
Geometry, 2nd ed., Alg. 7.2) with the orthogonality constraint imposed afterwards.

What it guarantees: it is exact for noise-free correspondences; under noise its affine stage has
a residual no larger than any camera's (the true one included), and scale and translation are
least-squares optimal for the rotation it chooses. It is not the maximum-likelihood
weak-perspective camera (a non-linear problem), so its own residual can exceed the true camera's
by a few percent; its error is first-order in the noise. The joint refinement stage
(``gauss-newton``) then minimises the residual over camera and coefficients together.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from igl_face.fitting.batch_algebra import (
    NotVectorisable,
    Slots,
    batch_affine_camera,
    batch_nearest_scaled_rotation,
)
from igl_face.fitting.batch_state import BatchCamera, BatchState
from igl_face.fitting.camera import FLIP, scaled_orthographic_camera
from igl_face.fitting.stages import CameraStage
from igl_face.fitting.state import FitState, fit_cache
from igl_face.plugin import Param


class ScaledOrthographic(CameraStage):
    """Scaled orthographic camera: linear affine fit, then the nearest scaled rotation (SVD)."""

    name = "scaled-orthographic"
    schema: ClassVar[dict[str, Param]] = {
        "refit_scale": Param(bool, "refit the scale by least squares after projecting onto a rotation"),
    }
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
        return state.replace(camera=scaled_orthographic_camera(P, L, w, refit_scale=self.refit_scale))

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once (stacked normal equations, closed-form polar factors)."""
        try:
            sl = Slots(batch)
        except NotVectorisable:
            return super().run_batch(batch)
        Pf, Pc = sl.points(batch.identity, batch.expression)
        P = np.concatenate([Pf, Pc], axis=1)
        L = np.concatenate([sl.L_f, sl.L_c], axis=1)
        w = np.concatenate([sl.w_f, sl.w_c], axis=1)
        A, t, ok = batch_affine_camera(P, L, w)
        s, R = batch_nearest_scaled_rotation(A)
        FR = FLIP @ R[:, :2]  # (B,2,3)
        wsum = w.sum(1)
        if self.refit_scale:
            sw = w / wsum[:, None]
            pc = np.matmul(sw[:, None], P)[:, 0]
            lc = np.matmul(sw[:, None], L)[:, 0]
            Q = np.matmul(P - pc[:, None], FR.transpose(0, 2, 1))
            num = np.einsum("bk,bk->b", sw, ((L - lc[:, None]) * Q).sum(2))
            den = np.einsum("bk,bk->b", sw, (Q * Q).sum(2))
            with np.errstate(invalid="ignore", divide="ignore"):
                s = np.maximum(num / den, 1e-12)
            t = lc - s[:, None] * np.matmul(FR, pc[:, :, None])[..., 0]
        else:
            proj = s[:, None, None] * np.matmul(P, FR.transpose(0, 2, 1))
            t = np.matmul(w[:, None], L - proj)[:, 0] / wsum[:, None]
        ok &= np.isfinite(s) & np.isfinite(R).all(axis=(1, 2)) & np.isfinite(t).all(1)
        out = batch.replace(camera=BatchCamera(s, R, t))
        return out.with_errors(~ok, "camera: the correspondences do not determine a camera")
