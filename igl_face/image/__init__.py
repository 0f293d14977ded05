"""Photos: reading and writing images, the triangle rasteriser, and the fit overlay.

- ``io``: ``read_image``, ``write_image`` (OpenCV, modes kept), ``image_size``, ``as_rgb``
- ``raster``: a z-buffer of a projected mesh (face id, barycentrics, depth per pixel)
- ``overlay``: the fitted mesh and landmarks drawn over the photo
- ``blend``: putting one photo's pixels into another: Lab colour matching, a sub-pixel feather,
  gradient-domain blending that cannot clip
"""

from igl_face.image.io import as_rgb, image_size, read_image, write_image

__all__ = ["as_rgb", "image_size", "read_image", "write_image"]
