"""Deprecated: the former ``igl_face.model``, now ``igl_face.fitting.model`` (the ibug constants are
``igl_face.fitting.landmarks``').

Kept for one release so that third-party plugins written against 0.1 keep working; importing it
warns. Import from the new modules instead.
"""

import warnings

from igl_face.fitting.landmarks import CHIN, CONTOUR_LEFT, CONTOUR_RIGHT  # noqa: F401
from igl_face.fitting.landmarks import N_IBUG68 as N_LANDMARKS  # noqa: F401
from igl_face.fitting.model import ModelInstance, ModelLoader, MorphableModel  # noqa: F401

warnings.warn(
    "igl_face.model is deprecated; import from igl_face.fitting.model",
    DeprecationWarning,
    stacklevel=2,
)
