"""One exception family for igl-face.

Every error a user can cause (a bad file, a bad argument, missing data) is an ``IglFaceError``
naming the file or argument and the problem. The CLI prints it as one line and exits with 2.
Library errors are translated into these at the boundary where they occur.
"""

from __future__ import annotations


class IglFaceError(Exception):
    """Base class of every error igl-face raises on purpose."""


class MeshError(IglFaceError, ValueError):
    """A mesh file or mesh array is malformed or unusable."""


class HandleError(IglFaceError, ValueError):
    """Handles (constrained vertices or surface points, targets, weights) are invalid."""


class LandmarkError(IglFaceError, ValueError):
    """Landmarks are malformed, too few, degenerate, or do not match the image or model."""


class ModelError(IglFaceError, ValueError):
    """A morphable model or its files are missing, corrupted or inconsistent."""


class FitError(IglFaceError, RuntimeError):
    """Fitting cannot proceed (for example a degenerate configuration)."""


class ImageError(IglFaceError, ValueError):
    """An image cannot be read, or does not match what it is used with."""


class PluginError(IglFaceError, LookupError):
    """A plugin is unknown, failed to load, or was given bad parameters."""


class DeformError(IglFaceError, ValueError):
    """A deformer cannot be applied to this mesh and handle set."""
