"""Ready-made comparison cases: the libigl tutorial set-ups and a model face with a smile.

``libigl_setup("knight")`` and ``libigl_setup("bust")`` give the libigl tutorial cases from the
shared data: the ARAP tutorial (405) with its knight and selection, each group moved as the
tutorial's animation moves it at ``anim_t = 0.5``, and the biharmonic tutorial (401) with the
bust of Max, group 1 moved by (0, -50, 0) and the other handle groups by (0, 0, -25).
``model_face_setup(model)`` gives a model's mean face with ten landmark handles and a smile
(``SMILE``), the case on which Face IK applies.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from igl_face.deform.handles import Handles
from igl_face.errors import IglFaceError
from igl_face.mesh import Mesh

# ---- the libigl tutorial set-ups ----------------------------------------------------------
LIBIGL_SETUPS = {
    "knight": ("meshes/decimated-knight.off", "meshes/decimated-knight-selection.dmat"),
    "bust": ("meshes/decimated-max.obj", "meshes/decimated-max-selection.dmat"),
}


def libigl_group_moves(name: str, V: np.ndarray) -> dict[int, np.ndarray]:
    """``{group: (3,) translation}`` of the handle groups in libigl tutorial ``name``.

    ``"knight"``: tutorial 405 (ARAP) at ``anim_t = 0.5``, with ``mid`` the bounding-box centre:
    group 0 by ``r0 (sin(pi/2), -(1 + cos(3pi/2)), 0)``, ``r0 = mid_x / 4``; group 1 by
    ``r1 (0, 1 + cos(1.15pi), -sin(0.15pi))`` and group 2 by ``r1 (sin(0.35pi), 0, 1 + cos(1.35pi))``,
    ``r1 = 0.15 mid_y``. ``"bust"``: tutorial 401 (biharmonic): group 0 fixed, group 1 by
    ``(0, -50, 0)``, every other group by ``(0, 0, -25)``.
    """
    if name == "knight":
        mid = 0.5 * (V.max(axis=0) + V.min(axis=0))
        t = 0.5
        r0, r1 = 0.25 * mid[0], 0.15 * mid[1]
        pi = math.pi
        return {
            0: np.array([r0 * math.sin(0.5 * t * 2 * pi), -(r0 + r0 * math.cos(pi + 0.5 * t * 2 * pi)), 0.0]),
            1: np.array([0.0, r1 + r1 * math.cos(pi + 0.15 * t * 2 * pi), -r1 * math.sin(0.15 * t * 2 * pi)]),
            2: np.array([r1 * math.sin(0.35 * t * 2 * pi), 0.0, r1 + r1 * math.cos(pi + 0.35 * t * 2 * pi)]),
        }
    if name == "bust":
        return {0: np.zeros(3), 1: np.array([0.0, -50.0, 0.0]), -1: np.array([0.0, 0.0, -25.0])}
    raise IglFaceError(f"no libigl set-up named {name!r}; known: {', '.join(LIBIGL_SETUPS)}")


def libigl_setup(name: str) -> tuple[Mesh, Handles]:
    """The mesh and moved handles of a libigl tutorial set-up (``"knight"``, ``"bust"``).

    Reads the shared data (``IGL_FACE_DATA``); raises ``IglFaceError`` when it is absent.
    """
    from igl_face import data
    from igl_face.mesh import load_mesh

    if name not in LIBIGL_SETUPS:
        raise IglFaceError(f"no libigl set-up named {name!r}; known: {', '.join(LIBIGL_SETUPS)}")
    mesh_rel, sel_rel = LIBIGL_SETUPS[name]
    mp, sp_ = data.find(mesh_rel), data.find(sel_rel)
    if mp is None or sp_ is None:
        raise IglFaceError(f"libigl set-up {name!r} needs {mesh_rel} and {sel_rel} under IGL_FACE_DATA")
    mesh = load_mesh(mp)
    handles = Handles.load(sp_, mesh.V, mesh.F)
    return mesh, handles.translated(libigl_group_moves(name, mesh.V))


# ---- a model face ---------------------------------------------------------------------------
SMILE = {
    # ibug-68 landmark (1-based): its move in mm on a face the size of the SFM mean (scaled to others)
    31: (0.0, 0.0, 0.0),  # nose tip
    37: (0.0, 0.0, 0.0),  # right eye, outer corner
    46: (0.0, 0.0, 0.0),  # left eye, outer corner
    20: (0.0, 3.0, 0.0),  # right brow, raised
    25: (0.0, 3.0, 0.0),  # left brow, raised
    49: (-4.0, 6.0, 0.0),  # right mouth corner, up and out
    55: (4.0, 6.0, 0.0),  # left mouth corner, up and out
    52: (0.0, 0.0, 0.0),  # upper lip, centre
    58: (0.0, -2.0, 0.0),  # lower lip, centre, slightly down
    9: (0.0, 0.0, 0.0),  # chin
}
"""The model-face case: ten landmark handles, a smile with raised brows."""

SFM_DIAGONAL = 262.3
"""Bounding-box diagonal of the SFM mean face (mm), the scale ``SMILE`` is written for."""


def model_face_setup(model: Any = "sfm") -> tuple[Mesh, Handles]:
    """A model's mean face (a model instance) with the ten ``SMILE`` landmark handles moved.

    ``model`` is a ``MorphableModel`` or a name or ``.npz`` path for ``load_model``. The group of
    each handle is its ibug landmark number.
    """
    from igl_face.fitting.model_io import load_model

    m = load_model(model) if isinstance(model, (str, os.PathLike)) else model
    mesh = m.mesh()
    lms = np.array(sorted(SMILE))
    idx = m.landmark_vertices[lms - 1]
    if (idx < 0).any():
        raise IglFaceError(f"model '{m.name}' has no vertex for ibug landmark(s) {lms[idx < 0].tolist()}")
    scale = mesh.bbox_diagonal / SFM_DIAGONAL
    moves = np.array([SMILE[i] for i in lms]) * scale
    handles = Handles.from_vertices(idx, mesh.V[idx] + moves, groups=lms)
    return mesh, handles
