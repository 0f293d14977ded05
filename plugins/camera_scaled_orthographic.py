"""Scaled orthographic (weak-perspective) camera from 3D-2D correspondences.

A linear least-squares fit of the affine camera ``x = A p + t`` on normalised points, followed by
the nearest scaled rotation of ``A`` (by SVD) and the least-squares scale and translation for that
rotation: the "Gold Standard" affine camera algorithm of Hartley and Zisserman (Multiple View
Geometry, 2nd ed., Alg. 7.2) with the orthogonality constraint imposed afterwards.
"""

from __future__ import annotations

from typing import ClassVar

from igl_face.fitting.camera import scaled_orthographic_camera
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
