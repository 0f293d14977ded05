"""Rigid motions of 3D points: Rodrigues' rotation of a rotation vector, and 4x4 rigid transforms.

One implementation serves the samples' drags, the handle-group moves, the conformance checks and
the fitter's Gauss-Newton pose updates.
"""

from __future__ import annotations

import math

import numpy as np

from igl_face.errors import IglFaceError


def rotation_vector_matrix(w: object) -> np.ndarray:
    """``R (3,3) float64 = exp([w]_x)``, the rotation by ``|w|`` radians about ``w (3,)`` (Rodrigues).

    Written on Python floats: a 3x3 built from numpy calls costs more than the arithmetic.
    """
    w0, w1, w2 = (float(x) for x in np.asarray(w, dtype=np.float64).reshape(3))
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = math.sqrt(th2)
    if th < 1e-12:
        a, b = 1.0, 0.5  # the series limits of sin(t)/t and (1 - cos t)/t^2
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([
        [1.0 - b * (w1 * w1 + w2 * w2), -a * w2 + b * w0 * w1, a * w1 + b * w0 * w2],
        [a * w2 + b * w0 * w1, 1.0 - b * (w0 * w0 + w2 * w2), -a * w0 + b * w1 * w2],
        [-a * w1 + b * w0 * w2, a * w0 + b * w1 * w2, 1.0 - b * (w0 * w0 + w1 * w1)],
    ])


def axis_angle_matrix(axis: object, angle: float) -> np.ndarray:
    """``R (3,3) float64``: the rotation by ``angle`` radians about the non-zero ``axis (3,)``."""
    a = np.asarray(axis, dtype=np.float64)
    n = float(np.linalg.norm(a)) if a.shape == (3,) else 0.0
    if not (n > 0 and math.isfinite(n)):
        raise IglFaceError(f"rotation axis must be a finite non-zero 3-vector, got {axis!r}")
    if not math.isfinite(angle):
        raise IglFaceError(f"rotation angle must be finite, got {angle!r}")
    return rotation_vector_matrix(a * (angle / n))


def rigid_transform(
    axis: object = (0.0, 0.0, 1.0),
    angle: float = 0.0,
    center: object = (0.0, 0.0, 0.0),
    translation: object = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """``(4,4) float64``: rotate by ``angle`` radians about ``axis`` through ``center``, then translate."""
    R = axis_angle_matrix(axis, angle)
    c = np.asarray(center, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c - R @ c + np.asarray(translation, dtype=np.float64)
    return T
