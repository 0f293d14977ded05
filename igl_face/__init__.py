"""igl-face: fit 3D morphable face models to photo landmarks and deform face meshes, on libigl.

The public API is re-exported here; heavy submodules are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from igl_face import kernel_cache, registry  # noqa: F401 (kernel_cache first: before any numba import)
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
from igl_face.plugin import Param, Plugin

__version__ = "0.1.0"

_LAZY = {
    # meshes
    "clean_mesh": "igl_face.mesh.cleanup",
    "simplify_mesh": "igl_face.mesh.simplify",
    "mesh_info": "igl_face.mesh.topology",
    # deformation
    "Deformer": "igl_face.deform.deformer",
    "PreparedDeformation": "igl_face.deform.deformer",
    "compare": "igl_face.deform.compare",
    # fitting
    "MorphableModel": "igl_face.fitting.model",
    "ModelInstance": "igl_face.fitting.model",
    "ModelLoader": "igl_face.fitting.model",
    "Camera": "igl_face.fitting.camera",
    "load_model": "igl_face.fitting.model_io",
    "load_landmarks": "igl_face.fitting.landmarks",
    "save_landmarks": "igl_face.fitting.landmarks",
    "fit": "igl_face.fitting.api",
    "fit_multi": "igl_face.fitting.api",
    "fit_batch": "igl_face.fitting.batch_fit",
    "BatchFitResult": "igl_face.fitting.batch_result",
    "FitResult": "igl_face.fitting.result",
    "extract_texture": "igl_face.fitting.texture",
    "merge_textures": "igl_face.fitting.texture",
    "write_glb": "igl_face.mesh.textured_io",
    "write_textured_obj": "igl_face.mesh.textured_io",
    "MultiFitResult": "igl_face.fitting.result",
    "FitState": "igl_face.fitting.state",
    "CameraStage": "igl_face.fitting.stages",
    "ContourStage": "igl_face.fitting.stages",
    "ExpressionStage": "igl_face.fitting.stages",
    "IdentityStage": "igl_face.fitting.stages",
    "RefineStage": "igl_face.fitting.stages",
    # photos: landmark detection
    "Detection": "igl_face.image.detection",
    "Detector": "igl_face.image.detection",
    "detect_faces": "igl_face.image.detection",
    "detect_landmarks": "igl_face.image.detection",
    # photo applications
    "swap_mouth": "igl_face.apps.mouth",
    "edit_photo": "igl_face.apps.edit",
}

__all__ = [
    "DeformError",
    "FitError",
    "HandleError",
    "Handles",
    "IglFaceError",
    "ImageError",
    "LandmarkError",
    "Mesh",
    "MeshError",
    "ModelError",
    "Param",
    "Plugin",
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


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
