"""The fitter's state for many independent faces at once (``BatchState``, ``BatchCamera``).

A ``BatchState`` holds the ``FitState`` fields of ``B`` faces as stacked arrays, so that a batched
stage (``CameraStage.run_batch`` and the other kinds) works on every face in a few numpy calls
instead of one Python call per face. ``state(i)`` gives face ``i`` as the usual ``FitState`` and
``from_states`` stacks them back: the stage base classes' default ``run_batch`` loops over the
single-face ``run`` with these two, so third-party stages work in a batch unchanged.

A stage that cannot fit some faces records a message in ``errors`` (``(B,)`` object, None where
fine); the batch driver takes those faces out and reports them, so one bad face never spoils the
batch.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igl_face.errors import IglFaceError
from igl_face.fitting.camera import FLIP, Camera, CameraModel
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.state import FitState


@dataclass(frozen=True, eq=False)
class BatchCamera:
    """Cameras of ``B`` faces: ``scale (B,)``, ``rotation (B,3,3)``, ``translation (B,2)`` pixels,
    ``affine (B,2,3)`` or None (NaN rows: that face's camera is scaled orthographic).

    Cameras of other models (``CameraModel`` that is not a ``Camera``, e.g. perspective) are kept
    as ``objects (B,)``: the arrays then hold what each one has (NaN otherwise), the methods loop
    over the objects, and the vectorised stages hand such batches to the loop over faces.
    """

    scale: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    affine: np.ndarray | None = None
    objects: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.scale.shape[0])

    @property
    def matrix(self) -> np.ndarray:
        """``(B,2,3)``: the linear part of each projection (``Camera.matrix``)."""
        if self.objects is not None:
            return np.stack([c.matrix for c in self.objects]) if len(self) else np.zeros((0, 2, 3))
        M = self.scale[:, None, None] * (FLIP @ self.rotation[:, :2])
        if self.affine is not None:
            has = np.isfinite(self.affine[:, 0, 0])
            M[has] = self.affine[has]
        return M

    @property
    def depth_scale(self) -> np.ndarray:
        """``(B,)`` pixels per model unit (``Camera.depth_scale``)."""
        if self.objects is not None:
            return np.array([c.depth_scale for c in self.objects], np.float64)
        d = self.scale.copy()
        if self.affine is not None:
            has = np.isfinite(self.affine[:, 0, 0])
            A = self.affine[has]
            d[has] = np.sqrt(np.abs(np.linalg.det(A @ A.transpose(0, 2, 1))))
        return d

    @property
    def yaw(self) -> np.ndarray:
        """``(B,)`` yaw in degrees (``Camera.euler_angles[0]``)."""
        if self.objects is not None:
            return np.array([c.euler_angles[0] for c in self.objects], np.float64)
        R = self.rotation
        return np.degrees(np.arctan2(-R[:, 2, 0], R[:, 2, 2]))

    def project(self, points: np.ndarray) -> np.ndarray:
        """``points (B,m,3)`` -> ``(B,m,2)`` pixels."""
        if self.objects is not None:
            return np.stack([c.project(P) for c, P in zip(self.objects, points, strict=True)]).reshape(
                *points.shape[:2], 2)
        return np.matmul(points, self.matrix.transpose(0, 2, 1)) + self.translation[:, None, :]

    def camera(self, i: int) -> Camera:
        """Face ``i``'s ``Camera`` (or its camera model)."""
        if self.objects is not None:
            return self.objects[i]
        A = None
        if self.affine is not None and np.isfinite(self.affine[i, 0, 0]):
            A = self.affine[i]
        return Camera(float(self.scale[i]), self.rotation[i], self.translation[i], affine=A)

    def take(self, idx: np.ndarray) -> BatchCamera:
        return BatchCamera(self.scale[idx], self.rotation[idx], self.translation[idx],
                           None if self.affine is None else self.affine[idx],
                           None if self.objects is None else self.objects[idx])

    @staticmethod
    def stack(cameras: Sequence[CameraModel | None]) -> BatchCamera | None:
        """The cameras stacked (None if every one is None; NaN for a missing one)."""
        if all(c is None for c in cameras):
            return None
        n = len(cameras)
        if any(c is not None and not isinstance(c, Camera) for c in cameras):
            objects = np.empty(n, object)
            objects[:] = list(cameras)
            def attr(c: Any, name: str, shape: tuple) -> np.ndarray:
                v = getattr(c, name, None) if c is not None else None
                return np.full(shape, np.nan) if v is None else np.asarray(v, np.float64).reshape(shape)

            return BatchCamera(np.array([c.depth_scale if c is not None else np.nan for c in cameras]),
                               np.stack([attr(c, "rotation", (3, 3)) for c in cameras]),
                               np.stack([attr(c, "translation", (2,)) for c in cameras]), None, objects)
        s, R, t = np.full(n, np.nan), np.full((n, 3, 3), np.nan), np.full((n, 2), np.nan)
        A = None
        for i, c in enumerate(cameras):
            if c is None:
                continue
            s[i], R[i], t[i] = c.scale, c.rotation, c.translation
            if c.affine is not None:
                if A is None:
                    A = np.full((n, 2, 3), np.nan)
                A[i] = c.affine
        return BatchCamera(s, R, t, A)


def _put(dst: np.ndarray, idx: np.ndarray, src: np.ndarray) -> np.ndarray:
    out = dst.copy()
    out[idx] = src
    return out


@dataclass(frozen=True, eq=False)
class BatchState:
    """``B`` independent faces during a fit (the ``FitState`` fields, stacked).

    Attributes
    ----------
    model : the morphable model (one for the batch)
    landmarks : (B,68,2) float64 pixels, NaN rows where missing
    image_sizes : (B,2) int64 (w, h), 0 where unknown
    camera : ``BatchCamera`` or None before the first camera stage
    identity : (B,p), expression : (B,q) float64
    correspondences : (B,68) int64 (-1: none), weights : (B,68) float64
    iteration : the driver's iteration counter
    diagnostics : ``{name: (B,) array}`` what the last stages report
    errors : (B,) object, None or the message of a face a stage could not fit
    """

    model: MorphableModel
    landmarks: np.ndarray
    image_sizes: np.ndarray
    camera: BatchCamera | None
    identity: np.ndarray
    expression: np.ndarray
    correspondences: np.ndarray
    weights: np.ndarray
    iteration: int = 0
    diagnostics: Mapping[str, np.ndarray] = field(default_factory=dict)
    errors: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.landmarks.shape[0])

    def replace(self, **changes: Any) -> BatchState:
        """A copy with some fields changed."""
        new = object.__new__(BatchState)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(changes)
        return new

    @property
    def failed(self) -> np.ndarray:
        """``(B,) bool``: faces a stage reported it could not fit."""
        if self.errors is None:
            return np.zeros(len(self), bool)
        return np.array([e is not None for e in self.errors], bool)

    def with_errors(self, mask: np.ndarray, message: str | Sequence[str]) -> BatchState:
        """The state with ``message`` recorded for the faces in ``mask (B,) bool`` (the first
        message of a face is kept)."""
        if not np.any(mask):
            return self
        errors = np.full(len(self), None, object) if self.errors is None else self.errors.copy()
        msgs = [message] * int(np.count_nonzero(mask)) if isinstance(message, str) else list(message)
        for i, m in zip(np.flatnonzero(mask), msgs, strict=True):
            if errors[i] is None:
                errors[i] = m
        return self.replace(errors=errors)

    def state(self, i: int) -> FitState:
        """Face ``i`` as a ``FitState``."""
        size = tuple(int(v) for v in self.image_sizes[i])
        L = self.landmarks[i].copy()
        L.setflags(write=False)
        diag = {k: v[i].item() if isinstance(v[i], np.generic) else v[i]
                for k, v in self.diagnostics.items() if v[i] is not None}
        return FitState(self.model, L, size if size[0] > 0 else None,
                        None if self.camera is None else self.camera.camera(i),
                        self.identity[i].copy(), self.expression[i].copy(),
                        self.correspondences[i].copy(), self.weights[i].copy(), self.iteration, diag)

    @staticmethod
    def from_states(states: Sequence[FitState], errors: Sequence[str | None] | None = None) -> BatchState:
        """The states stacked (one model; diagnostics missing on a face are None)."""
        s0 = states[0]
        keys: dict[str, None] = {}
        for s in states:
            keys.update(dict.fromkeys(s.diagnostics))
        diag = {}
        for k in keys:
            vals = [s.diagnostics.get(k) for s in states]
            if all(isinstance(v, (bool, np.bool_)) for v in vals):
                diag[k] = np.array(vals, bool)
            elif all(isinstance(v, (int, float, np.number)) and not isinstance(v, bool) for v in vals):
                diag[k] = np.array(vals, np.float64 if any(isinstance(v, float) for v in vals) else np.int64)
            else:
                arr = np.empty(len(vals), object)
                arr[:] = vals
                diag[k] = arr
        sizes = np.array([s.image_size or (0, 0) for s in states], np.int64).reshape(-1, 2)
        errs = None
        if errors is not None and any(e is not None for e in errors):
            errs = np.empty(len(states), object)
            errs[:] = list(errors)
        return BatchState(
            s0.model, np.stack([s.landmarks for s in states]), sizes,
            BatchCamera.stack([s.camera for s in states]),
            np.stack([s.identity for s in states]), np.stack([s.expression for s in states]),
            np.stack([s.correspondences for s in states]), np.stack([s.weights for s in states]),
            s0.iteration, diag, errs,
        )

    def take(self, idx: np.ndarray) -> BatchState:
        """The faces ``idx`` (an index array) as their own batch."""
        return BatchState(
            self.model, self.landmarks[idx], self.image_sizes[idx],
            None if self.camera is None else self.camera.take(idx),
            self.identity[idx], self.expression[idx], self.correspondences[idx], self.weights[idx],
            self.iteration, {k: v[idx] for k, v in self.diagnostics.items()},
            None if self.errors is None else self.errors[idx],
        )

    def put(self, idx: np.ndarray, sub: BatchState) -> BatchState:
        """This batch with the faces ``idx`` replaced by ``sub``'s (in order)."""
        cam = self.camera
        if sub.camera is not None and (sub.camera.objects is not None or (
                cam is not None and cam.objects is not None)):
            cams = [None if cam is None or not np.isfinite(cam.scale[i]) else cam.camera(i)
                    for i in range(len(self))]
            for j, i in enumerate(idx):
                cams[int(i)] = sub.camera.camera(j)
            cam = BatchCamera.stack(cams)
        elif sub.camera is not None:
            if cam is None:
                n = len(self)
                cam = BatchCamera(np.full(n, np.nan), np.full((n, 3, 3), np.nan), np.full((n, 2), np.nan))
            A = cam.affine
            if sub.camera.affine is not None:
                A = np.full((len(self), 2, 3), np.nan) if A is None else A.copy()
                A[idx] = sub.camera.affine
            elif A is not None:
                A = _put(A, idx, np.full((len(idx), 2, 3), np.nan))
            cam = BatchCamera(_put(cam.scale, idx, sub.camera.scale),
                              _put(cam.rotation, idx, sub.camera.rotation),
                              _put(cam.translation, idx, sub.camera.translation), A)
        diag = dict(self.diagnostics)
        for k, v in sub.diagnostics.items():
            if k in diag and diag[k].dtype == v.dtype:
                diag[k] = _put(diag[k], idx, v)
            else:
                base = np.full(len(self), None, object)
                if k in diag:
                    base[:] = list(diag[k])
                base[idx] = list(v)
                diag[k] = base
        errors = self.errors
        if sub.errors is not None:
            errors = np.full(len(self), None, object) if errors is None else errors.copy()
            errors[idx] = sub.errors
        return BatchState(
            self.model, self.landmarks, self.image_sizes, cam,
            _put(self.identity, idx, sub.identity), _put(self.expression, idx, sub.expression),
            _put(self.correspondences, idx, sub.correspondences), _put(self.weights, idx, sub.weights),
            sub.iteration, diag, errors,
        )


def map_states(batch: BatchState, run: Callable[[FitState], FitState]) -> BatchState:
    """``run`` on each face of ``batch`` in turn (the base classes' default ``run_batch``).

    A face whose ``run`` raises an igl-face error keeps its input state and gets the message in
    ``errors``; faces already in error are passed through.
    """
    prior = batch.failed
    out: list[FitState] = []
    errors: list[str | None] = []
    for i in range(len(batch)):
        s = batch.state(i)
        if prior[i]:
            out.append(s)
            errors.append(batch.errors[i])
            continue
        try:
            out.append(run(s))
            errors.append(None)
        except IglFaceError as exc:
            out.append(s)
            errors.append(str(exc))
    new = BatchState.from_states(out, errors)
    if new.camera is None and batch.camera is not None:
        new = new.replace(camera=batch.camera)
    return new.replace(iteration=batch.iteration)
