"""The deformer interface: prepare once for a mesh and handles, then solve per drag.

Every deformation method is a plugin of kind ``deformer``::

    deformer = registry.create("deformer", "arap", iterations=10)
    prepared = deformer.prepare(mesh, handles)   # factorisations happen here, once
    V = prepared.solve(targets)                  # (n,3) float64, cheap, once per mouse move
    V = prepared.solve(new_targets, initial=V)   # iterative methods may start from the last result

``prepare`` validates the handles against the mesh and raises ``HandleError`` or ``DeformError``
with a clear message; ``solve`` validates the targets. Neither modifies its inputs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from igl_face.capabilities import CAPABILITIES as _ALL_CAPABILITIES
from igl_face.deform.handles import Handles
from igl_face.errors import DeformError, HandleError
from igl_face.mesh import Mesh
from igl_face.plugin import Plugin

CAPABILITIES = _ALL_CAPABILITIES["deformer"]
"""What a deformer may declare (``igl_face.capabilities``); the registry refuses any other name."""

HANDLE_TOLERANCE = 1e-6
"""The default declared handle tolerance, relative to the mesh's bounding-box diagonal: a method
with hard handles meets them to rounding (about 1e-15 of the diagonal); this leaves room for
iterative solvers and single-precision steps while catching a method that misses its handles."""


class PreparedDeformation(ABC):
    """A deformer bound to one mesh and handle set, with its factorisations done."""

    mesh: Mesh
    handles: Handles

    @abstractmethod
    def solve(self, targets: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """Deformed vertices ``(n,3) float64`` for handle ``targets (k,3) float64``.

        ``initial (n,3)`` is a starting guess for iterative methods (ignored by direct ones);
        ``None`` starts from the rest mesh, so that repeated solves are deterministic.
        """

    @property
    def info(self) -> dict[str, Any]:
        """Diagnostics of the last solve (iterations, energies, coefficients, ...)."""
        return dict(getattr(self, "_info", {}))


class Deformer(Plugin, ABC):
    """Base class of deformer plugins."""

    kind: ClassVar[str] = "deformer"
    handle_tolerance_relative: ClassVar[float] = HANDLE_TOLERANCE
    """How far (times the bounding-box diagonal) a result may miss its handles; a method with
    ``approximate_handles`` declares its own, larger one (or overrides ``handle_tolerance``)."""

    def handle_tolerance(self, mesh: Mesh) -> float:
        """The largest handle error ``max_i |points_i(V) - target_i|`` (mesh units) this method
        promises on ``mesh``: a comparison marks a result beyond it as failed (missed handles).

        Default: ``handle_tolerance_relative`` times the bounding-box diagonal.
        """
        return float(self.handle_tolerance_relative) * mesh.bbox_diagonal

    @abstractmethod
    def prepare(self, mesh: Mesh, handles: Handles) -> PreparedDeformation:
        """Bind to ``mesh`` and ``handles`` and do the per-mesh work (factorisations)."""

    def deform(self, mesh: Mesh, handles: Handles) -> np.ndarray:
        """One-shot convenience: ``prepare(mesh, handles).solve(handles.targets)``."""
        return self.prepare(mesh, handles).solve(handles.targets)


def check_inputs(name: str, mesh: object, handles: object) -> None:
    """Raise unless ``mesh`` is a ``Mesh`` and ``handles`` valid ``Handles`` for it."""
    if not isinstance(mesh, Mesh):
        raise DeformError(f"{name}: mesh must be an igl_face.Mesh, got {type(mesh).__name__}")
    if not isinstance(handles, Handles):
        raise HandleError(f"{name}: handles must be igl_face.Handles, got {type(handles).__name__}")
    handles.check(mesh.n_vertices)
    from igl_face.deform.handles import check_reach

    check_reach(mesh.V, handles.targets, f"{name}: handles")


def check_initial(initial: object, shape: tuple[int, ...]) -> np.ndarray:
    """A solve's warm start ``initial`` as a fresh ``(n,3) float64`` array; ``DeformError`` unless it is
    numeric, of ``shape`` and finite."""
    try:
        U = np.array(initial, dtype=np.float64, order="C")
    except (TypeError, ValueError):
        raise DeformError("initial must be a numeric (n,3) array") from None
    if U.shape != shape:
        raise DeformError(f"initial must have shape {shape}, got {U.shape}")
    if not np.isfinite(U).all():
        raise DeformError("initial contains NaN or infinite values")
    return U
