"""Mesh deformation: the one interface every deformer plugin implements, and what they share.

- ``deformer``: ``Deformer`` / ``PreparedDeformation`` (prepare once, solve per drag), capabilities
- ``handles``, ``handles_io``: the constraints (vertex and surface-point handles), JSON and ``.dmat``
- ``quadratic``: the prepared constrained quadratic solver (CHOLMOD) the linear methods share
- ``laplacian``: cotangent Laplacian, masses, k-harmonic operators
- ``arap``: the as-rigid-as-possible terms, covariance scatter and energy; ``rotations``: rotation fits
- ``metrics``: distortion measures (Dirichlet energy, area change, displacement)
- ``compare``: every method on the same case, a report; ``render``: pictures of meshes

``igl_face.deform`` keeps the names plugins imported from the former ``igl_face/deform.py``.
"""

from igl_face.deform.deformer import CAPABILITIES, Deformer, PreparedDeformation, check_inputs
from igl_face.deform.handles import Handles

__all__ = ["CAPABILITIES", "Deformer", "Handles", "PreparedDeformation", "check_inputs"]
