"""The pinhole (perspective) camera: rotation, translation and focal length, model space to pixels.

A model point ``p`` goes to the camera frame as ``q = R p`` (``R`` the rotation; the face looks
down +z towards the camera, as in ``igl_face.fitting.camera``) and lies at distance
``D = tz - q_z`` in front of the camera, laterally at ``(q_x + tx, q_y + ty)``; it projects to

    u = cx + f (q_x + tx) / D,      v = cy - f (q_y + ty) / D

with ``f`` the focal length in pixels and ``(cx, cy)`` the principal point (the image centre
unless given). As ``tz`` grows with ``f / tz`` fixed this becomes the scaled orthographic camera
of scale ``f / tz``; ``from_scaled_orthographic`` is that limit inverted, the closed-form start
of a fit. Depth is ``f q_z / D`` (pixels, larger nearer): it is affine in the image within a
triangle (``1 / D`` is), so the rasteriser's screen-space interpolation is exact.

Local parameters for refinement (``CameraModel``): a left rotation vector (3), ``tx``, ``ty``,
``log tz`` and, when the focal length is estimated, ``log f`` under a Gaussian prior on ``log f``
(``focal_prior``: mean and standard deviation); a focal length from the photo (EXIF) or the user
is held fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from igl_face.errors import FitError
from igl_face.fitting.camera import Camera, CameraModel, euler_from_rotation, skew

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
"""The diagonal of a 35 mm film frame: a "35 mm equivalent" focal length ``F`` is ``F /
43.27`` image diagonals (CIPA DC-004)."""

DEFAULT_FOCAL_35MM = 40.0
"""The prior's mean focal length (35 mm equivalent) when the photo does not say: between a phone's
wide camera (26-28 mm) and a portrait lens (50-85 mm)."""


def focal_from_35mm(f35: float, size: tuple[int, int]) -> float:
    """Focal length in pixels of a 35 mm equivalent focal length on an image of ``size (w, h)``."""
    return float(f35) / FULL_FRAME_DIAGONAL_MM * math.hypot(*size)


def focal_from_mm(focal_mm: float, sensor_mm: float, width: int) -> float:
    """Focal length in pixels from the lens's focal length and the sensor width (both mm)."""
    return float(focal_mm) / float(sensor_mm) * int(width)


@dataclass(frozen=True, eq=False)
class PerspectiveCamera(CameraModel):
    """Pinhole camera: ``rotation (3,3)``, ``offset (3,)`` = ``(tx, ty, tz)`` model units, ``focal``
    pixels, ``principal (2,)`` pixels; ``focal_prior`` ``(mean of log f, sd)`` or None (fixed)."""

    rotation: np.ndarray
    offset: np.ndarray
    focal: float
    principal: np.ndarray
    focal_prior: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotation", np.asarray(self.rotation, np.float64).reshape(3, 3))
        object.__setattr__(self, "offset", np.asarray(self.offset, np.float64).reshape(3))
        object.__setattr__(self, "principal", np.asarray(self.principal, np.float64).reshape(2))
        object.__setattr__(self, "focal", float(self.focal))
        if not (self.focal > 0 and self.offset[2] > 0 and np.isfinite(self.offset).all()):
            raise FitError(f"perspective camera: focal {self.focal} and distance {self.offset[2]} "
                           "must be positive")

    # ---- the projection contract -----------------------------------------------------------
    def _frame(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        P = np.asarray(points, np.float64).reshape(-1, 3)
        q = P @ self.rotation.T
        X = q[:, 0] + self.offset[0]
        Y = q[:, 1] + self.offset[1]
        D = self.offset[2] - q[:, 2]
        if np.any(D <= 0):
            raise FitError("perspective camera: a point lies behind the camera")
        return q, X, Y, D

    def project(self, points: np.ndarray) -> np.ndarray:
        """``points (k,3)`` model space -> ``(k,2)`` pixels (x right, y down)."""
        _, X, Y, D = self._frame(points)
        f = self.focal
        return np.column_stack([self.principal[0] + f * X / D, self.principal[1] - f * Y / D])

    def depth(self, points: np.ndarray) -> np.ndarray:
        """``(k,)`` ``f q_z / D`` in pixels, larger nearer (affine in the image, see the module)."""
        q, _, _, D = self._frame(points)
        return self.focal * q[:, 2] / D

    @property
    def centre(self) -> np.ndarray:
        """``(3,)`` the camera's centre in model space."""
        return self.rotation.T @ np.array([-self.offset[0], -self.offset[1], self.offset[2]])

    def view_directions(self, points: np.ndarray) -> np.ndarray:
        """``(k,3)`` unit vectors from each point towards the camera's centre."""
        d = self.centre - np.asarray(points, np.float64).reshape(-1, 3)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @property
    def depth_axis(self) -> np.ndarray:
        """``(3,)`` the optical axis towards the camera, in model space."""
        return self.rotation[2].copy()

    @property
    def depth_scale(self) -> float:
        """``f / tz``: pixels per model unit at the model origin."""
        return self.focal / self.offset[2]

    @property
    def scale(self) -> float:
        """The scaled orthographic scale of this camera at the model origin, ``f / tz``."""
        return self.depth_scale

    @property
    def translation(self) -> np.ndarray:  # type: ignore[override]
        """``(2,)`` pixels: the image of the model origin."""
        return self.principal + self.focal / self.offset[2] * np.array([self.offset[0], -self.offset[1]])

    @property
    def matrix(self) -> np.ndarray:
        """``(2,3)`` the projection's Jacobian at the model origin (its weak-perspective part)."""
        return self.point_jacobian(np.zeros((1, 3)))[0]

    def unproject(self, xy: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Model-space points ``(k,3)`` whose image is ``xy (k,2)`` at ``depth (k,)``."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        z = np.asarray(depth, np.float64).reshape(-1)
        qz = z * self.offset[2] / (self.focal + z)
        D = self.offset[2] - qz
        X = (xy[:, 0] - self.principal[0]) * D / self.focal
        Y = -(xy[:, 1] - self.principal[1]) * D / self.focal
        q = np.column_stack([X - self.offset[0], Y - self.offset[1], qz])
        return q @ self.rotation

    @property
    def euler_angles(self) -> tuple[float, float, float]:
        return euler_from_rotation(self.rotation)

    def to_dict(self) -> dict:
        """JSON-ready description (``scale`` and ``translation`` as for a scaled orthographic camera,
        at the model origin)."""
        return {
            "model": "perspective",
            "rotation": self.rotation.tolist(),
            "offset": self.offset.tolist(),
            "distance": float(self.offset[2]),
            "focal_px": self.focal,
            "principal_point": self.principal.tolist(),
            "focal_estimated": self.focal_prior is not None,
            "scale": self.scale,
            "translation": self.translation.tolist(),
        }

    # ---- the parameterisation --------------------------------------------------------------
    @property
    def n_params(self) -> int:
        """``[w (3), tx, ty, log tz]`` and, when the focal length is estimated, ``log f``."""
        return 6 if self.focal_prior is None else 7

    def point_jacobian(self, points: np.ndarray) -> np.ndarray:
        _, X, Y, D = self._frame(points)
        return np.matmul(self._dq(X, Y, D), self.rotation)

    def _dq(self, X: np.ndarray, Y: np.ndarray, D: np.ndarray) -> np.ndarray:
        """``(k,2,3)``: derivative of the projection with respect to ``q`` (camera frame)."""
        f = self.focal
        J = np.zeros((X.size, 2, 3))
        J[:, 0, 0] = f / D
        J[:, 0, 2] = f * X / D**2
        J[:, 1, 1] = -f / D
        J[:, 1, 2] = -f * Y / D**2
        return J

    def param_jacobian(self, points: np.ndarray) -> np.ndarray:
        q, X, Y, D = self._frame(points)
        dq = self._dq(X, Y, D)
        f, tz = self.focal, self.offset[2]
        J = np.zeros((X.size, 2, self.n_params))
        J[:, :, 0:3] = -np.matmul(dq, skew(q))  # d(exp([w]x) q)/dw = -[q]x
        J[:, 0, 3] = f / D
        J[:, 1, 4] = -f / D
        J[:, 0, 5] = -f * X * tz / D**2
        J[:, 1, 5] = f * Y * tz / D**2
        if self.focal_prior is not None:
            J[:, 0, 6] = f * X / D
            J[:, 1, 6] = -f * Y / D
        return J

    def updated(self, step: np.ndarray) -> PerspectiveCamera:
        from igl_face.mesh.transform import rotation_vector_matrix

        d = np.asarray(step, np.float64)
        off = np.array([self.offset[0] + d[3], self.offset[1] + d[4], self.offset[2] * math.exp(d[5])])
        f = self.focal * math.exp(d[6]) if self.focal_prior is not None else self.focal
        return PerspectiveCamera(rotation_vector_matrix(d[:3]) @ self.rotation, off, f, self.principal,
                                 self.focal_prior)

    def prior_residuals(self) -> tuple[np.ndarray, np.ndarray]:
        """The focal length's prior ``((log f - mean) / sd)``, when it is estimated."""
        if self.focal_prior is None:
            return np.zeros(0), np.zeros((0, 6))
        mean, sd = self.focal_prior
        J = np.zeros((1, 7))
        J[0, 6] = 1.0 / sd
        return np.array([(math.log(self.focal) - mean) / sd]), J

    # ---- construction ----------------------------------------------------------------------
    @classmethod
    def from_scaled_orthographic(cls, cam: Camera, focal: float, principal: np.ndarray,
                                 focal_prior: tuple[float, float] | None = None) -> PerspectiveCamera:
        """The pinhole camera with ``cam``'s rotation whose model origin projects where ``cam``
        puts it, at the distance ``f / s`` that gives the origin ``cam``'s scale."""
        s = cam.depth_scale
        tz = focal / s
        c = np.asarray(principal, np.float64)
        t = cam.translation
        return cls(cam.rotation, [(t[0] - c[0]) / s, -(t[1] - c[1]) / s, tz], focal, c, focal_prior)


def refine_camera(cam: CameraModel, P: np.ndarray, L: np.ndarray, w: np.ndarray, steps: int = 10,
                  tolerance: float = 1e-8) -> CameraModel:
    """The camera minimising ``sum w ||project(P) - L||^2`` (+ its prior) from ``cam``, by
    Levenberg-Marquardt over its local parameters (points fixed).

    ``P : (k,3)`` model points, ``L : (k,2)`` pixels, ``w : (k,)`` weights.
    """
    def energy(c: CameraModel) -> float:
        r = c.project(P) - L
        pr, _ = c.prior_residuals()
        return float(w @ (r * r).sum(1) + pr @ pr)

    E = energy(cam)
    mu = 1e-4
    for _ in range(steps):
        r = cam.project(P) - L
        J = cam.param_jacobian(P)
        Jw = J * w[:, None, None]
        H = np.einsum("krm,krn->mn", Jw, J)
        g = np.einsum("krm,kr->m", Jw, r)
        pr, pJ = cam.prior_residuals()
        H += pJ.T @ pJ
        g += pJ.T @ pr
        while True:
            Hd = H + mu * np.diag(np.diag(H) + 1e-12)
            try:
                cand = cam.updated(-np.linalg.solve(Hd, g))
                E1 = energy(cand)
            except (FitError, np.linalg.LinAlgError):
                E1 = math.inf
            if E1 <= E:
                mu = max(mu / 10.0, 1e-9)
                break
            mu *= 10.0
            if mu > 1e8:
                return cam
        done = tolerance * max(E, 1e-300) >= E - E1
        cam, E = cand, E1
        if done:
            break
    return cam


__all__ = ["DEFAULT_FOCAL_35MM", "PerspectiveCamera", "focal_from_35mm", "focal_from_mm", "refine_camera"]
