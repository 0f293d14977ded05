"""The result of ``fit_batch``: ``BatchFitResult``, arrays over the faces of a batch."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from igl_face.errors import FitError
from igl_face.fitting.batch_algebra import quaternion_from_rotation
from igl_face.fitting.camera import Camera
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.result import FitResult
from igl_face.plugin import Plugin

STATUSES = ("ok", "not-converged", "invalid", "failed")
"""A face's ``status``: ``ok`` (converged), ``not-converged`` (stopped at ``max_iterations``; the
result is usable), ``invalid`` (the input was rejected: too few usable landmarks, collinear or
infinite points, a bad image size) and ``failed`` (a stage could not fit it); ``message`` says
why for the last three."""


@dataclass(frozen=True, eq=False)
class BatchFitResult:
    """Fits of ``B`` independent faces, as arrays (row ``i`` is face ``i``).

    Attributes
    ----------
    model : the morphable model; stages : the stage plugins used, by kind
    identity : (B,p) float64, expression : (B,q) float64 (NaN for invalid / failed faces)
    scale : (B,), rotation : (B,3,3), translation : (B,2) pixels: the scaled orthographic camera
    affine : (B,2,3) or None, the affine camera matrix where the camera stage is affine
    landmarks : (B,68,2) input pixels (NaN: missing); image_sizes : (B,2) int64 (0: unknown)
    correspondences : (B,68) int64 model vertex per landmark (-1: none)
    projected : (B,68,2), residuals : (B,68) pixels (NaN where unused)
    rms_residual_px : (B,) pixels, iterations : (B,) int64, converged : (B,) bool
    status : (B,) str (``STATUSES``), message : (B,) str ('' when ok)
    history_change, history_rms : (B,T) float64 per-iteration coefficient change and rms residual
        (NaN after a face stopped)
    timings : seconds, total and per stage kind, for the whole batch
    cameras : (B,) object, each face's camera model, where the camera stage gives cameras other
        than ``Camera`` (e.g. perspective; ``scale`` then holds their ``depth_scale``), else None
    """

    model: MorphableModel
    identity: np.ndarray
    expression: np.ndarray
    scale: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    affine: np.ndarray | None
    landmarks: np.ndarray
    image_sizes: np.ndarray
    correspondences: np.ndarray
    projected: np.ndarray
    residuals: np.ndarray
    rms_residual_px: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    message: np.ndarray
    history_change: np.ndarray
    history_rms: np.ndarray
    stages: Mapping[str, Plugin | None] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)
    cameras: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.identity.shape[0])

    @property
    def ok(self) -> np.ndarray:
        """``(B,) bool``: faces with a fit (status ``ok`` or ``not-converged``)."""
        return (self.status == "ok") | (self.status == "not-converged")

    @property
    def quaternion(self) -> np.ndarray:
        """``(B,4)`` the rotations as unit quaternions ``(w, x, y, z)``, ``w >= 0`` (NaN where no fit)."""
        out = np.full((len(self), 4), np.nan)
        ok = self.ok & np.isfinite(self.rotation).all(axis=(1, 2))
        if ok.any():
            out[ok] = quaternion_from_rotation(self.rotation[ok])
        return out

    @property
    def yaw_pitch_roll(self) -> np.ndarray:
        """``(B,3)`` degrees (``Camera.euler_angles``)."""
        R = self.rotation
        return np.degrees(np.stack([np.arctan2(-R[:, 2, 0], R[:, 2, 2]),
                                    np.arcsin(np.clip(R[:, 2, 1], -1, 1)),
                                    np.arctan2(-R[:, 0, 1], R[:, 1, 1])], 1))

    def camera(self, i: int) -> Camera:
        """Face ``i``'s ``Camera`` (its camera model, for other camera stages)."""
        if self.cameras is not None and self.cameras[i] is not None:
            return self.cameras[i]
        A = None
        if self.affine is not None and np.isfinite(self.affine[i]).all():
            A = self.affine[i]
        return Camera(float(self.scale[i]), self.rotation[i], self.translation[i], affine=A)

    def vertices(self, i: int) -> np.ndarray:
        """``(N,3)`` fitted shape of face ``i``."""
        self._check(i)
        return self.model.shape(self.identity[i], self.expression[i])

    def _check(self, i: int) -> None:
        if not self.ok[i]:
            raise FitError(f"face {i}: {self.status[i]}: {self.message[i]}")

    def result(self, i: int) -> FitResult:
        """Face ``i`` as the usual ``FitResult`` (raises ``FitError`` for an invalid / failed
        face). Its history holds, per iteration, ``iteration``, ``change`` and ``rms_residual_px``."""
        self._check(i)
        n = int(self.iterations[i])
        hist = tuple({"iteration": t, "change": float(self.history_change[i, t]),
                      "rms_residual_px": float(self.history_rms[i, t])} for t in range(n))
        arrays = [self.identity[i].copy(), self.expression[i].copy(), self.landmarks[i].copy(),
                  self.correspondences[i].copy(), self.projected[i].copy(), self.residuals[i].copy()]
        for a in arrays:
            a.setflags(write=False)
        a, e, L, corr, proj, res = arrays
        size = tuple(int(v) for v in self.image_sizes[i])
        return FitResult(
            model=self.model, identity=a, expression=e, camera=self.camera(i), landmarks=L,
            correspondences=corr, projected=proj, residuals=res, iterations=n,
            converged=bool(self.converged[i]), history=hist, image_size=size if size[0] > 0 else None,
            stages=self.stages, timings={"total": float(self.timings.get("total", 0.0)) / max(len(self), 1)},
        )

    @staticmethod
    def concatenate(parts: list[BatchFitResult]) -> BatchFitResult:
        """The results of consecutive blocks of faces as one."""
        if len(parts) == 1:
            return parts[0]
        p0 = parts[0]
        T = max(p.history_change.shape[1] for p in parts)

        def pad(a: np.ndarray) -> np.ndarray:
            return np.pad(a, ((0, 0), (0, T - a.shape[1])), constant_values=np.nan)

        cat = {}
        for name in ("identity", "expression", "scale", "rotation", "translation", "landmarks",
                     "image_sizes", "correspondences", "projected", "residuals", "rms_residual_px",
                     "iterations", "converged", "status", "message"):
            cat[name] = np.concatenate([getattr(p, name) for p in parts])
        if all(p.affine is None for p in parts):
            affine = None
        else:
            affine = np.concatenate([np.full((len(p), 2, 3), np.nan) if p.affine is None else p.affine
                                     for p in parts])
        cameras = None
        if any(p.cameras is not None for p in parts):
            cameras = np.empty(sum(len(p) for p in parts), object)
            o = 0
            for p in parts:
                if p.cameras is not None:
                    cameras[o : o + len(p)] = p.cameras
                o += len(p)
        timings: dict[str, float] = {}
        for p in parts:
            for k, v in p.timings.items():
                timings[k] = timings.get(k, 0.0) + v
        return BatchFitResult(
            model=p0.model, affine=affine,
            history_change=np.concatenate([pad(p.history_change) for p in parts]),
            history_rms=np.concatenate([pad(p.history_rms) for p in parts]), stages=p0.stages,
            timings=timings, cameras=cameras, **cat,
        )
