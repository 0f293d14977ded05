"""Deprecated: the former ``igl_face.stages``.

Now ``igl_face.fitting.stages``, ``igl_face.fitting.state``, ``igl_face.fitting.outline`` and
``igl_face.fitting.solvers``.

Kept for one release so that third-party plugins written against 0.1 keep working; importing it
warns. Import from the new modules instead.
"""

import warnings

from igl_face.fitting.outline import (  # noqa: F401
    OUTLINE_PITCHES,
    OUTLINE_YAWS,
    contour_landmarks,
    fixed_correspondences,
    outline_candidates_by_view,
    outline_rows,
)
from igl_face.fitting.solvers import (  # noqa: F401
    bounded_least_squares,
    coefficient_system,
    spd_solve,
)
from igl_face.fitting.stages import (  # noqa: F401
    CameraStage,
    ContourStage,
    ExpressionStage,
    IdentityStage,
    RefineStage,
)
from igl_face.fitting.state import (  # noqa: F401
    DEFAULT_NOISE,
    EYE_CORNERS,
    FitCache,
    FitState,
    fit_cache,
    noise_pixels,
)

warnings.warn(
    "igl_face.stages is deprecated; import from "
    "igl_face.fitting.stages / igl_face.fitting.state / igl_face.fitting.outline / igl_face.fitting.solvers",
    DeprecationWarning,
    stacklevel=2,
)
