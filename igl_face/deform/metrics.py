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


# ---- per-face distortion (for pictures and distortion summaries) ----------------------------
def face_angles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,3) float64`` interior angle (radians) at each corner of each triangle."""
    P = np.asarray(V, dtype=np.float64)[np.asarray(F)]
    out = np.empty((len(P), 3))
    for c in range(3):
        a = P[:, (c + 1) % 3] - P[:, c]
        b = P[:, (c + 2) % 3] - P[:, c]
        out[:, c] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
    return out


def face_angle_distortion(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64`` mean absolute change of a triangle's three corner angles, in degrees.

    0 for a similarity (conformal on the triangle); no deformer here minimises it by
    construction, which makes its summary ``angle_distortion`` a fair criterion between them.
    """
    V0, V, F = _check_pair(V0, V, F)
    return np.degrees(np.abs(face_angles(V, F) - face_angles(V0, F)).mean(axis=1))


def face_area_distortion(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64`` ``|log(a_f / a0_f)|``: 0 for an area-preserving face; 0 where ``a0_f = 0``."""
    V0, V, F = _check_pair(V0, V, F)
    a0, a = face_areas(V0, F), face_areas(V, F)
    out = np.zeros(len(F))
    ok = a0 > 0
    out[ok] = np.abs(np.log(np.maximum(a[ok], 1e-300) / a0[ok]))
    return out


def face_arap_energy(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64`` ARAP energy density of each triangle: its element energy over its rest area.

    The element energy (one best rotation per triangle, ``arap.arap_terms(..., "elements")``,
    Liu et al., "A local/global approach to mesh parameterization", SGP 2008) is local to the
    face, so it can be drawn per face; divided by the rest area, it does not depend on the
    triangle's size. 0 for a rigid motion of the face.
    """
    from igl_face.deform.arap import arap_terms, covariance_scatter, covariances
    from igl_face.deform.rotations import fit_rotations

    V0, V, F = _check_pair(V0, V, F)
    terms = arap_terms(V0, F, "elements")
    P = fit_rotations(covariances(covariance_scatter(V0, terms), V), method="svd")
    r, s, d, w, n_rot = terms
    res = (V[s] - V[d]) - np.einsum("tba,tb->ta", P[r], V0[s] - V0[d])
    energy = np.bincount(r, weights=w * np.einsum("ti,ti->t", res, res), minlength=n_rot)
    a0 = face_areas(V0, F)
    return np.where(a0 > 0, energy / np.where(a0 > 0, a0, 1.0), 0.0)


def face_displacement(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64`` mean displacement ``|V - V0|`` of each triangle's three vertices."""
    V0, V, F = _check_pair(V0, V, F)
    return np.linalg.norm(V - V0, axis=1)[F].mean(axis=1)


FACE_MEASURES = {
    "displacement": (face_displacement, "displacement (mean of the face's vertices)"),
    "arap": (face_arap_energy, "ARAP energy density (per-triangle rotation, / rest area)"),
    "area": (face_area_distortion, "area distortion |log(area / rest area)|"),
    "angle": (face_angle_distortion, "angle distortion (mean |change of corner angle|, degrees)"),
}
"""``--colour`` choices: ``{name: (per-face function (V0, V, F) -> (m,), colour-bar label)}``."""


def area_weighted_mean(values: np.ndarray, V0: np.ndarray, F: np.ndarray) -> float:
    """The mean of per-face ``values (m,)`` weighted by the rest areas."""
    a0 = face_areas(V0, F)
    total = a0.sum()
    if total <= 0:
        raise MeshError("V0: the rest mesh has zero area")
    return float(values @ a0 / total)
