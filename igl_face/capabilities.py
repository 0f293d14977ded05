"""The capability names a plugin may declare, per kind, and what each promises.

A plugin declares ``capabilities`` (a frozenset of names) instead of being recognised by its name;
code and conformance checks read them (``"needs_model" in cls.capabilities``). A misspelt name would
silently turn a check off, so the registry refuses, when a plugin is registered, any name that is
not listed here for its kind (``check_capabilities``). New capabilities are added here, with what
they promise.
"""

from __future__ import annotations

import difflib

from igl_face.errors import PluginError

CAPABILITIES: dict[str, dict[str, str]] = {
    "deformer": {
        "soft_handles": "handles may carry weights (soft constraints)",
        "surface_handles": "handles may sit at surface points (a face and barycentric coordinates)",
        "rigid_invariant": "a rigid motion of mesh and targets moves the result by the same motion",
        "needs_model": "the mesh must be a morphable-model instance (Mesh.instance)",
        "iterative": "solve iterates and accepts an initial guess",
        "approximate_handles": "handles are met in the least-squares sense, not exactly",
    },
    "camera": {
        "rotation": "the camera is a scaled rotation (weak perspective): a pose in 3D",
        "affine": "the camera is a general 2x3 affine projection (no pose)",
        "perspective": "the camera is a pinhole (perspective) projection with a focal length",
    },
    "contour": {
        "both_sides": "contour landmarks are matched on both sides of the face in every pose",
        "needs_contour_candidates": "needs the model's contour candidate vertices",
    },
    "expression": {
        "bounded": "coefficients are kept within the model's expression bounds",
        "prior": "coefficients are regularised by a Gaussian prior",
    },
    "identity": {
        "multi_view": "one identity is solved from several views at once",
        "prior": "coefficients are regularised by a Gaussian prior",
    },
    "refine": {
        "multi_view": "refines several views with a shared identity",
        "prior": "coefficients are regularised by a Gaussian prior",
        "joint": "camera and coefficients are refined together",
    },
    "detector": {
        "facemesh468": "detects MediaPipe FaceMesh's 468 points (mapped to ibug-68 by the core)",
        "multi_face": "finds every face in a photo, not only the largest",
        "rotation": "finds faces turned in the image plane (the photo need not be upright)",
    },
    "model": {
        "ibug68": "the model maps the 68 ibug landmarks to vertices",
        "contours": "the model has contour candidate vertices for the face outline",
        "blendshapes": "the model's expressions are named blendshapes",
        "pca": "the model's expressions are a PCA model with a Gaussian prior",
        "albedo": "the model has a per-vertex albedo (colour) model",
    },
}
"""``{kind: {capability: what it promises}}``."""


def check_capabilities(cls: type, kind: str, name: str) -> None:
    """Raise ``PluginError`` if ``cls.capabilities`` is not a set of names known for ``kind``."""
    caps = getattr(cls, "capabilities", frozenset())
    if isinstance(caps, str) or not isinstance(caps, (set, frozenset, tuple, list)):
        raise PluginError(f"{kind} plugin '{name}': capabilities must be a frozenset of names, got {caps!r}")
    known = CAPABILITIES.get(kind, {})
    for c in caps:
        if c not in known:
            close = difflib.get_close_matches(str(c), list(known), n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise PluginError(
                f"{kind} plugin '{name}' declares an unknown capability {c!r}{hint} Known for {kind}: "
                f"{', '.join(known) or 'none'}"
            )


__all__ = ["CAPABILITIES", "check_capabilities"]
