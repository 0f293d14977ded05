"""The weak-perspective (scaled orthographic) and affine camera: model space to image pixels.

Model space is the model's own (SFM: millimetres, y up, the face looking down +z). Image space is
pixels, x to the right, y down, origin at the top-left corner of the image, so the centre of the
pixel in column ``c`` and row ``r`` is ``(c + 0.5, r + 0.5)``. ``Camera.project`` is the one place
that converts between the two.

A scaled orthographic camera maps a point ``p`` to ``s * D @ (R @ p)[:2] + t`` with ``D =
diag(1, -1)`` (model y up, image y down); depth along the viewing axis is ``s * (R @ p)[2]``,
larger meaning nearer the viewer. An affine camera replaces ``s * D @ R[:2]`` by any ``(2,3)``
matrix ``A``; its depth axis is the unit normal of ``A``'s rows.

``CameraModel`` is the interface every fitted camera implements: the projection contract
(``project``, ``to_image``, ``depth``, ``view_directions``, ``depth_axis``, ``depth_scale``,
``euler_angles``, ``to_dict``) and a parameterisation for joint refinement: ``n_params`` local
parameters, ``param_jacobian`` and ``point_jacobian`` (the projection's derivatives with respect to
them and to the model points), ``updated`` (the camera moved by a parameter step) and
``prior_residuals`` (a camera's own prior, for example on a focal length). A refine stage works
through it alone, so it serves every camera plugin (``Camera`` here; ``PerspectiveCamera`` in
``igl_face.fitting.perspective``) and, batched, every view at once.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from igl_face.errors import FitError

FLIP = np.diag([1.0, -1.0])


class CameraModel(ABC):
    """The interface of a fitted camera: projection and a local parameterisation (see the module)."""

    is_affine: bool = False
    """True when the projection is affine, ``project(p) = matrix @ p + translation`` exactly
    (``point_jacobian`` is then ``matrix`` for every point, and Gram matrices can be memoised)."""

    rotation: np.ndarray
    translation: np.ndarray

    @abstractmethod
    def project(self, points: np.ndarray) -> np.ndarray:
        """``points (k,3)`` model space -> ``(k,2)`` pixels (x right, y down)."""

    @abstractmethod
    def depth(self, points: np.ndarray) -> np.ndarray:
        """``(k,)`` depth in pixel units, larger nearer, affine in the image within a triangle."""

    @abstractmethod
    def view_directions(self, points: np.ndarray) -> np.ndarray:
        """``(k,3)`` unit vectors from each point towards the camera (model space)."""

    @property
    @abstractmethod
    def depth_axis(self) -> np.ndarray:
        """``(3,)`` unit vector from the face towards the camera (model space)."""

    @property
    @abstractmethod
    def depth_scale(self) -> float:
        """Pixels per model unit at the face (the landmark noise scales with it)."""

    @property
    @abstractmethod
    def matrix(self) -> np.ndarray:
        """``(2,3)``: the projection's linear part (exact when ``is_affine``, else its
        linearisation at the model origin)."""

    @property
    @abstractmethod
    def n_params(self) -> int:
        """Number of local parameters of ``param_jacobian`` and ``updated``."""

    @abstractmethod
    def point_jacobian(self, points: np.ndarray) -> np.ndarray:
        """``(k,2,3)``: derivative of each point's projection with respect to the point."""

    @abstractmethod
    def param_jacobian(self, points: np.ndarray) -> np.ndarray:
        """``(k,2,n_params)``: derivative of each point's projection with respect to a step of
        the local parameters at zero."""

    @abstractmethod
    def updated(self, step: np.ndarray) -> CameraModel:
        """The camera moved by ``step (n_params,)`` of the local parameters."""

    def prior_residuals(self) -> tuple[np.ndarray, np.ndarray]:
        """``(r (j,), J (j, n_params))``: whitened residuals of the camera's own prior (added to
        the energy as ``r.r``) and their Jacobian; none by default."""
        return np.zeros(0), np.zeros((0, self.n_params))

    def to_image(self, points: np.ndarray) -> np.ndarray:
        """``(k,3)``: columns pixel x, pixel y, depth (larger nearer)."""
        return np.column_stack([self.project(points), self.depth(points)])

    @property
    def euler_angles(self) -> tuple[float, float, float]:
        """``(yaw, pitch, roll)`` of ``rotation`` in degrees (see ``rotation_from_euler``)."""
        return euler_from_rotation(self.rotation)


def skew(v: np.ndarray) -> np.ndarray:
    """``(k,3,3)`` cross-product matrices ``[v]x`` of ``v (k,3)``."""
    K = np.zeros((*v.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return K


@dataclass(frozen=True, eq=False)
class Camera(CameraModel):
    """``scale`` float, ``rotation (3,3)``, ``translation (2,)`` pixels; ``affine (2,3)`` optional."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    affine: np.ndarray | None = None

    is_affine = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, np.float64).reshape(3, 3))
        object.__setattr__(self, "translation", np.asarray(self.translation, np.float64).reshape(2))
        if self.affine is not None:
            object.__setattr__(self, "affine", np.asarray(self.affine, np.float64).reshape(2, 3))

    @property
    def matrix(self) -> np.ndarray:
        """``(2,3)``: the linear part of the projection, ``x_img = matrix @ p + translation``."""
        if self.affine is not None:
            return self.affine
        return self.scale * (FLIP @ self.rotation[:2])

    @property
    def depth_axis(self) -> np.ndarray:
        """``(3,)`` unit vector in model space pointing from the face towards the camera."""
        if self.affine is not None:
            n = np.cross(self.affine[0], -self.affine[1])
            return n / np.linalg.norm(n)
        return self.rotation[2].copy()

    def project(self, points: np.ndarray) -> np.ndarray:
        """``points (k,3)`` model space -> ``(k,2)`` pixels (x right, y down)."""
        P = np.asarray(points, np.float64)
        return P @ self.matrix.T + self.translation

    @property
    def depth_scale(self) -> float:
        """Pixels per model unit along the depth axis (``scale``; for an affine camera the
        geometric mean of its two axis lengths)."""
        if self.affine is None:
            return self.scale
        return float(np.sqrt(abs(np.linalg.det(self.affine @ self.affine.T))))

    def depth(self, points: np.ndarray) -> np.ndarray:
        """``(k,)`` depth of ``points (k,3)`` in pixel units; larger is nearer the viewer."""
        return self.depth_scale * (np.asarray(points, np.float64) @ self.depth_axis)

    def view_directions(self, points: np.ndarray) -> np.ndarray:
        """``(k,3)`` unit vectors in model space from each of ``points (k,3)`` towards the viewer
        (for this camera the same ``depth_axis`` for every point)."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        return np.broadcast_to(self.depth_axis, P.shape).copy()

    @property
    def n_params(self) -> int:
        """6 (a left rotation vector, log-scale, translation) or, affine, 8 (``A``, translation)."""
        return 8 if self.affine is not None else 6

    def point_jacobian(self, points: np.ndarray) -> np.ndarray:
        """``(k,2,3)``: ``matrix`` for every point."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        return np.broadcast_to(self.matrix, (len(P), 2, 3)).copy()

    def param_jacobian(self, points: np.ndarray) -> np.ndarray:
        """``(k,2,n_params)``; scaled orthographic: ``[w (3), log s, tx, ty]`` with ``R <-
        exp([w]x) R``; affine: the rows of ``A`` then the translation."""
        P = np.asarray(points, np.float64).reshape(-1, 3)
        J = np.zeros((len(P), 2, self.n_params))
        if self.affine is not None:
            J[:, 0, 0:3] = P
            J[:, 1, 3:6] = P
            J[:, 0, 6] = 1.0
            J[:, 1, 7] = 1.0
            return J
        sq = self.scale * (P @ self.rotation.T)
        J[:, 0, 1], J[:, 0, 2] = sq[:, 2], -sq[:, 1]
        J[:, 1, 0], J[:, 1, 2] = sq[:, 2], -sq[:, 0]
        J[:, :, 3] = sq[:, :2] * [1.0, -1.0]
        J[:, 0, 4] = 1.0
        J[:, 1, 5] = 1.0
        return J

    def updated(self, step: np.ndarray) -> Camera:
        """The camera moved by ``step`` (see ``param_jacobian``)."""
        d = np.asarray(step, np.float64)
        if self.affine is not None:
            A = self.affine + d[:6].reshape(2, 3)
            s, R = nearest_scaled_rotation(A)
            return Camera(s, R, self.translation + d[6:8], affine=A)
        from igl_face.mesh.transform import rotation_vector_matrix

        return Camera(self.scale * math.exp(d[3]), rotation_vector_matrix(d[:3]) @ self.rotation,
                      self.translation + d[4:6])

    def unproject(self, xy: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Model-space points ``(k,3)`` whose image is ``xy (k,2)`` at ``depth (k,)``."""
        M = np.vstack([self.matrix, self.depth_scale * self.depth_axis])
        rhs = np.column_stack(
            [np.asarray(xy, np.float64) - self.translation, np.asarray(depth, np.float64)]
        )
        return np.linalg.solve(M, rhs.T).T

    def to_dict(self) -> dict:
        """JSON-ready description."""
        d = {
            "scale": self.scale,
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
        }
        if self.affine is not None:
            d["affine"] = self.affine.tolist()
        return d


def rotation_from_euler(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``(3,3)`` rotation ``Rz(roll) @ Rx(pitch) @ Ry(yaw)`` from angles in degrees.

    Positive yaw turns the face (model ``+z``) towards image right (model ``+x``, the subject's
    left: eos's sign); positive pitch turns it up (model ``+y``); roll turns it about the view axis.
    """
    y, p, r = np.radians([yaw, pitch, roll])
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    Rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Rx @ Ry


def euler_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` in degrees of ``R (3,3)``, inverting ``rotation_from_euler``."""
    R = np.asarray(R, np.float64)
    pitch = np.arcsin(np.clip(R[2, 1], -1.0, 1.0))
    yaw = np.arctan2(-R[2, 0], R[2, 2])
    roll = np.arctan2(-R[0, 1], R[1, 1])
    return float(np.degrees(yaw)), float(np.degrees(pitch)), float(np.degrees(roll))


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


def scaled_orthographic_camera(P: np.ndarray, L: np.ndarray, w: np.ndarray, *,
                               refit_scale: bool = True) -> Camera:
    """The scaled orthographic camera of ``P (k,3)`` -> ``L (k,2)`` with weights ``w (k,)``: the
    linear affine camera, its nearest scaled rotation, then (``refit_scale``) the least-squares scale
    and translation for that rotation (Hartley and Zisserman, Alg. 7.2, with the orthogonality
    imposed afterwards)."""
    A, t = affine_camera(P, L, w)
    s, R = nearest_scaled_rotation(A)
    if refit_scale:
        sw = w / w.sum()
        pc, lc = sw @ P, sw @ L
        Q = (P - pc) @ (FLIP @ R[:2]).T
        s = max(float(sw @ ((L - lc) * Q).sum(1)) / float(sw @ (Q * Q).sum(1)), 1e-12)
        t = lc - s * (FLIP @ R[:2]) @ pc
    else:
        t = (w @ (L - s * P @ (FLIP @ R[:2]).T)) / w.sum()
    return Camera(s, R, t)
