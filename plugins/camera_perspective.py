"""Perspective (pinhole) camera from 3D-2D correspondences: rotation, translation, focal length.

A close-up photo is not a weak-perspective view: at 40 cm the nose is about 10% nearer than the
ears and is magnified by as much. The stage starts from the closed-form scaled orthographic camera
(``igl_face.fitting.camera.scaled_orthographic_camera``), turns it into the pinhole camera with
the same rotation and image of the model origin at the distance that keeps its scale
(``PerspectiveCamera.from_scaled_orthographic``), and refines the pose by Levenberg-Marquardt on
the reprojection error; the refine stage then estimates it jointly with the shape through the
camera's parameterisation (``igl_face.fitting.camera.CameraModel``).

The focal length, in order: ``focal_px``; ``focal_mm`` with ``sensor_mm`` (the sensor width); a
35 mm equivalent ``focal_35mm`` (the photo's EXIF ``FocalLengthIn35mmFilm``, which the command line
reads); all held fixed. Otherwise it is estimated with a log-normal prior around ``prior_35mm``
(standard deviation ``prior_sd`` in log units): landmarks alone determine it poorly.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from igl_face.errors import FitError
from igl_face.fitting.camera import scaled_orthographic_camera
from igl_face.fitting.perspective import (
    DEFAULT_FOCAL_35MM,
    PerspectiveCamera,
    focal_from_35mm,
    focal_from_mm,
    refine_camera,
)
from igl_face.fitting.stages import CameraStage
from igl_face.fitting.state import FitState, fit_cache
from igl_face.plugin import Param

_POSITIVE = {"low": 0.0, "low_open": True}


class Perspective(CameraStage):
    """Pinhole camera: closed-form start from the scaled orthographic one, then refined pose."""

    name = "perspective"
    schema: ClassVar[dict[str, Param]] = {
        "focal_px": Param(float, "focal length in pixels (none: from the options below)", optional=True,
                          **_POSITIVE),
        "focal_mm": Param(float, "lens focal length in mm, with sensor_mm (none: not given)", optional=True,
                          **_POSITIVE),
        "sensor_mm": Param(float, "sensor width in mm, for focal_mm", **_POSITIVE),
        "focal_35mm": Param(float, "35 mm equivalent focal length, e.g. from EXIF (none: not given)",
                            optional=True, **_POSITIVE),
        "principal_x": Param(float, "principal point x in pixels (none: the image centre)", optional=True),
        "principal_y": Param(float, "principal point y in pixels (none: the image centre)", optional=True),
        "prior_35mm": Param(float, "mean of the focal length's prior (35 mm equivalent) when estimated",
                            **_POSITIVE),
        "prior_sd": Param(float, "standard deviation of log focal length in the prior", **_POSITIVE),
        "steps": Param(int, "Levenberg-Marquardt steps on the pose", low=0, high=1000),
    }
    capabilities = frozenset({"rotation", "perspective"})

    def __init__(self, *, focal_px: float | None = None, focal_mm: float | None = None,
                 sensor_mm: float = 36.0, focal_35mm: float | None = None, principal_x: float | None = None,
                 principal_y: float | None = None, prior_35mm: float = DEFAULT_FOCAL_35MM,
                 prior_sd: float = 0.5, steps: int = 10) -> None:
        self.focal_px = focal_px
        self.focal_mm = focal_mm
        self.sensor_mm = sensor_mm
        self.focal_35mm = focal_35mm
        self.principal_x = principal_x
        self.principal_y = principal_y
        self.prior_35mm = prior_35mm
        self.prior_sd = prior_sd
        self.steps = steps

    def focal(self, size: tuple[int, int]) -> tuple[float, tuple[float, float] | None]:
        """``(focal in pixels, prior)``: the prior ``(mean log f, sd)`` when it is estimated."""
        if self.focal_px is not None:
            return float(self.focal_px), None
        if self.focal_mm is not None:
            return focal_from_mm(self.focal_mm, self.sensor_mm, size[0]), None
        if self.focal_35mm is not None:
            return focal_from_35mm(self.focal_35mm, size), None
        f = focal_from_35mm(self.prior_35mm, size)
        return f, (math.log(f), float(self.prior_sd))

    def run(self, state: FitState) -> FitState:
        size = state.image_size
        if size is None and (self.principal_x is None or self.principal_y is None or (
                self.focal_px is None and self.focal_mm is None and self.focal_35mm is None)):
            raise FitError("perspective camera: the image size is needed (for the principal point and "
                           "focal length); pass image_size, or principal_x, principal_y and focal_px")
        cache = fit_cache(state.model)
        idx = state.active
        P = cache.points(cache.row_of[state.correspondences[idx]], state.identity, state.expression)
        L = state.landmarks[idx]
        w = state.weights[idx]
        c = np.array([size[0] / 2 if self.principal_x is None else self.principal_x,
                      size[1] / 2 if self.principal_y is None else self.principal_y], np.float64)
        prev = state.camera
        if isinstance(prev, PerspectiveCamera):
            start = prev
        else:
            focal, prior = self.focal(size if size is not None else (0, 0))
            so = scaled_orthographic_camera(P, L, w)
            start = PerspectiveCamera.from_scaled_orthographic(so, focal, c, None)
            start = refine_camera(start, P, L, w, self.steps)  # the pose at this focal length
            if prior is not None:
                start = PerspectiveCamera(start.rotation, start.offset, start.focal, c, prior)
        return state.replace(camera=refine_camera(start, P, L, w, self.steps))
