"""Deprecated: the former ``igl_face.energies``.

Now ``igl_face.deform.arap``, ``igl_face.deform.laplacian`` and ``igl_face.deform.metrics``.

Kept for one release so that third-party plugins written against 0.1 keep working; importing it
warns. Import from the new modules instead.
"""

import warnings

from igl_face.deform.arap import (  # noqa: F401
    ARAP_ENERGIES,
    EDGES,
    ArapScatter,
    ArapTerms,
    arap_energy,
    arap_scatter,
    arap_terms,
    covariance_scatter,
    covariances,
    rotation_rhs,
)
from igl_face.deform.laplacian import (  # noqa: F401
    cotangent_operators,
    cotangent_weights,
    cotmatrix,
    kharmonic_operator,
    laplacian_form,
    vertex_adjacency,
)
from igl_face.deform.metrics import (  # noqa: F401
    area_change,
    dirichlet_energy,
    face_areas,
    max_displacement,
    max_face_area_change,
)

warnings.warn(
    "igl_face.energies is deprecated; import from "
    "igl_face.deform.arap / igl_face.deform.laplacian / igl_face.deform.metrics",
    DeprecationWarning,
    stacklevel=2,
)
