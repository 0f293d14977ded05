"""Deprecated: the former ``igl_face.model``, now ``igl_face.fitting.model``.

Kept for one release so that third-party plugins written against 0.1 keep working; importing it
warns. Import from the new modules instead.
"""

import warnings

from igl_face.fitting.model import (  # noqa: F401
    CHIN,
    CONTOUR_LEFT,
    CONTOUR_RIGHT,
    N_LANDMARKS,
    ModelInstance,
    ModelLoader,
    MorphableModel,
)

warnings.warn(
    "igl_face.model is deprecated; import from igl_face.fitting.model",
    DeprecationWarning,
    stacklevel=2,
)
