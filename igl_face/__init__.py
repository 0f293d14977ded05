"""igl-face: fit 3D morphable face models to photo landmarks and deform face meshes, on libigl.

The public API is re-exported here; heavy submodules are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from igl_face.deform.handles import Handles
from igl_face.errors import (
    DeformError,
    FitError,
    HandleError,
    IglFaceError,
    ImageError,
    LandmarkError,
    MeshError,
    ModelError,
    PluginError,
)
from igl_face.mesh import Mesh, load_mesh, save_mesh
from igl_face.registry import registry

__version__ = "0.1.0"

_LAZY = {
    "MorphableModel": "igl_face.fitting.model",
    "ModelInstance": "igl_face.fitting.model",
    "Camera": "igl_face.fitting.camera",
    "clean_mesh": "igl_face.mesh.cleanup",
    "simplify_mesh": "igl_face.mesh.simplify",
    "mesh_info": "igl_face.mesh.topology",
    "load_model": "igl_face.fitting.model_io",
    "load_landmarks": "igl_face.fitting.landmarks",
    "fit": "igl_face.fitting.api",
    "fit_multi": "igl_face.fitting.api",
    "FitResult": "igl_face.fitting.result",
    "compare": "igl_face.deform.compare",
    "swap_mouth": "igl_face.apps.mouth",
    "edit_photo": "igl_face.apps.edit",
}

__all__ = [
    "DeformError",
    "FitError",
    "HandleError",
    "IglFaceError",
    "ImageError",
    "LandmarkError",
    "Handles",
    "Mesh",
    "MeshError",
    "ModelError",
    "PluginError",
    "load_mesh",
    "registry",
    "save_mesh",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'igl_face' has no attribute {name!r}")
