"""Deprecated: the former ``igl_face.rotations``, now ``igl_face.deform.rotations``.

Kept for one release so that third-party plugins written against 0.1 keep working; importing it
warns. Import from the new modules instead.
"""

import warnings

from igl_face.deform.rotations import (  # noqa: F401
    ADJUGATE_MIN,
    FIRST_COLUMN_MIN,
    METHODS,
    PARALLEL_MIN_THREADS,
    PARALLEL_THRESHOLD,
    fit_rotations,
    fit_rotations_sparse,
    fit_rotations_svd,
    scatter_rotations,
    use_parallel,
)

warnings.warn(
    "igl_face.rotations is deprecated; import from igl_face.deform.rotations",
    DeprecationWarning,
    stacklevel=2,
)
