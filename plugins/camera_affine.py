"""Affine camera from 3D-2D correspondences (linear least squares on normalised points).

Hartley and Zisserman, Multiple View Geometry (2nd ed.), Alg. 7.2. The camera keeps the nearest
scaled rotation as its ``scale`` and ``rotation`` (for yaw-dependent stages), and projects with
the affine matrix itself.
"""

from __future__ import annotations

import numpy as np

from igl_face.fitting.batch_algebra import (
    NotVectorisable,
    Slots,
    batch_affine_camera,
    batch_nearest_scaled_rotation,
)
from igl_face.fitting.batch_state import BatchCamera, BatchState
from igl_face.fitting.camera import Camera, affine_camera, nearest_scaled_rotation
from igl_face.fitting.stages import CameraStage
from igl_face.fitting.state import FitState, fit_cache


class Affine(CameraStage):
    """Affine camera: the linear least-squares 2x3 projection and translation."""

    name = "affine"
    capabilities = frozenset({"affine"})

    def __init__(self) -> None:
        pass

    def run(self, state: FitState) -> FitState:
        cache = fit_cache(state.model)
        idx = state.active
        P = cache.points(cache.row_of[state.correspondences[idx]], state.identity, state.expression)
        A, t = affine_camera(P, state.landmarks[idx], state.weights[idx])
        s, R = nearest_scaled_rotation(A)
        return state.replace(camera=Camera(s, R, t, affine=A))

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once."""
        try:
            sl = Slots(batch)
        except NotVectorisable:
            return super().run_batch(batch)
        Pf, Pc = sl.points(batch.identity, batch.expression)
        A, t, ok = batch_affine_camera(np.concatenate([Pf, Pc], 1), np.concatenate([sl.L_f, sl.L_c], 1),
                                       np.concatenate([sl.w_f, sl.w_c], 1))
        s, R = batch_nearest_scaled_rotation(A)
        ok &= np.isfinite(R).all(axis=(1, 2))
        out = batch.replace(camera=BatchCamera(s, R, t, A))
        return out.with_errors(~ok, "camera: the correspondences do not determine a camera")
