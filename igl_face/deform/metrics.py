"""Distortion measures for comparing deformations of one rest mesh ``V0`` into ``V``.

``dirichlet_energy`` (of the displacement), ``face_areas``, ``area_change`` (total, signed),
``max_face_area_change`` and ``max_displacement``; the ARAP energy is ``igl_face.deform.arap``'s.
"""

from __future__ import annotations

import numpy as np

from igl_face.deform.laplacian import cotmatrix, laplacian_form
from igl_face.errors import MeshError
from igl_face.mesh import validate_arrays


def _check_pair(V0: object, V: object, F: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V0a, Fa = validate_arrays(V0, F, source="V0")
    Va, _ = validate_arrays(V, Fa, source="V")
    if Va.shape != V0a.shape:
        raise MeshError(f"V has shape {Va.shape} but the rest vertices V0 have {V0a.shape}")
    return V0a, Va, Fa


def dirichlet_energy(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """``1/2 tr(D^T (-L) D)`` of the displacement ``D = V - V0``, cotangent Laplacian ``L`` of ``V0``."""
    V0, V, F = _check_pair(V0, V, F)
    return 0.5 * laplacian_form(cotmatrix(V0, F), V - V0)


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64`` triangle areas."""
    P = np.asarray(V, dtype=np.float64)[np.asarray(F)]
    return 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)


def area_change(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Relative change of the total surface area, signed: ``(A(V) - A(V0)) / A(V0)``."""
    V0, V, F = _check_pair(V0, V, F)
    a0 = face_areas(V0, F).sum()
    if a0 <= 0:
        raise MeshError("V0: the rest mesh has zero area")
    return float((face_areas(V, F).sum() - a0) / a0)


def max_face_area_change(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Largest relative area change of one face, ``max |a_f - a0_f| / a0_f``.

    Faces of zero rest area are skipped.
    """
    V0, V, F = _check_pair(V0, V, F)
    a0 = face_areas(V0, F)
    a = face_areas(V, F)
    ok = a0 > 0
    if not ok.any():
        raise MeshError("V0: the rest mesh has zero area")
    return float(np.max(np.abs(a[ok] - a0[ok]) / a0[ok]))


def max_displacement(V0: np.ndarray, V: np.ndarray) -> float:
    """Largest vertex displacement ``max_i |V[i] - V0[i]|``."""
    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    if V.shape != V0.shape or V0.ndim != 2 or V0.shape[1] != 3:
        raise MeshError(f"V and V0 must both have shape (n,3), got {V.shape} and {V0.shape}")
    return float(np.linalg.norm(V - V0, axis=1).max())
