"""Photo applications built on a fit: mouth substitution and face editing.

- ``photo``: what both share (fitting a photo, landmark checks, colour layouts, previews)
- ``mouth``: ``swap_mouth``, the mouth of one photo carried into another, over
  ``correspondence`` (where each target pixel's surface point is in the source) and
  ``inner_mouth`` (the lip opening as a part of its own)
- ``edit``: ``edit_photo``, a photo warped by a mesh deformation dragged on the fitted face
"""
