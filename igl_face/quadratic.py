"""Deprecated: the former ``igl_face.quadratic``, now ``igl_face.deform.quadratic``.

Kept for one release so that third-party plugins written against 0.1 keep working; importing it
warns. Import from the new modules instead.
"""

import warnings

from igl_face.deform.quadratic import (  # noqa: F401
    CholeskyFactor,
    ConstrainedQuadratic,
    check_constrained,
    single_blas_thread,
    unconstrained_components,
)

warnings.warn(
    "igl_face.quadratic is deprecated; import from igl_face.deform.quadratic",
    DeprecationWarning,
    stacklevel=2,
)
