"""Mesh deformation: the one interface every deformer plugin implements, and what they share.

- ``deformer``: ``Deformer`` / ``PreparedDeformation`` (prepare once, solve per drag), capabilities
- ``handles``, ``handles_io``: the constraints (vertex and surface-point handles), JSON and ``.dmat``
- ``quadratic``: the prepared constrained quadratic solver (CHOLMOD) the linear methods share
- ``laplacian``: cotangent Laplacian, masses, k-harmonic operators
- ``arap``: the as-rigid-as-possible terms, covariance scatter and energy; ``rotations``: rotation fits
- ``metrics``: distortion measures (Dirichlet energy, area change, displacement; per-face angle, area
  and ARAP distortion)
- ``compare``: methods and variants on the same case, measured, and the verdict; ``report``: its
  files; ``render``: pictures of meshes (upright front and side views); ``cases``: ready-made cases
- ``reference``: regression references across methods (``--write-reference``, ``--check``)
- ``suite``, ``suite_summary``: a collection of cases run as one job, and its summary

``igl_face.deform`` keeps the names plugins imported from the former ``igl_face/deform.py``.
"""

from igl_face.deform.deformer import CAPABILITIES, Deformer, PreparedDeformation, check_initial, check_inputs
from igl_face.deform.handles import Handles

__all__ = ["CAPABILITIES", "Deformer", "Handles", "PreparedDeformation", "check_initial", "check_inputs"]
