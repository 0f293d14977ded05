"""The fitter's state and its stage kinds: camera, contour, expression, identity, refine.

A fit is a list of stages run by coordinate descent (``igl_face.fitting.driver``). Each stage is a plugin
of its kind: it reads a ``FitState`` and returns a new one, never mutating its input and never
calling another stage. Camera, contour and expression stages work on one view; identity and refine
stages take every view of one person at once (``Sequence[FitState]``), since they share the
identity.

The energy all stages descend (per view, ``sigma`` the landmark noise in pixels) is

    E = sum_i w_i ||P(m_i(a, e)) - l_i||^2 / sigma^2 + ||a||^2 + prior(e)

with ``P`` the camera, ``m_i`` the model point in correspondence with landmark ``l_i``, ``a`` the
identity and ``e`` the expression coefficients: the maximum a posteriori estimate under the
model's PCA prior and Gaussian pixel noise (Blanz and Vetter 1999; Aldrian and Smith 2013).

Every kind also has a batched form, ``run_batch(batch: BatchState) -> BatchState``, for many
independent faces at once (``igl_face.fit_batch``): each face is its own person, so identity and
refine stages treat each face as one view. The default loops over ``run`` (third-party stages work
unchanged); the built-in stages override it with a vectorised form that gives the same result.

``FitCache`` holds what every fit of one model needs (the basis rows of the vertices that can be
in correspondence, the vertices that can lie on the projected outline), computed once per model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

from igl_face.fitting.batch_state import BatchState, map_states
from igl_face.fitting.state import FitState
from igl_face.plugin import Plugin


# ---- stage kinds ----------------------------------------------------------------------------
class CameraStage(Plugin, ABC):
    """Base class of camera stages (kind ``camera``): estimate the camera of one view."""

    kind: ClassVar[str] = "camera"

    @abstractmethod
    def run(self, state: FitState) -> FitState:
        """The state with a new ``camera`` fitted to the active correspondences."""

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face of ``batch`` (the default loops over faces; override it with a
        vectorised form that gives the same result)."""
        return map_states(batch, self.run)


class ContourStage(Plugin, ABC):
    """Base class of contour stages (kind ``contour``): correspondences of the outline landmarks."""

    kind: ClassVar[str] = "contour"

    @abstractmethod
    def run(self, state: FitState) -> FitState:
        """The state with new ``correspondences``/``weights`` for ibug 1-8 and 10-17."""

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face of ``batch`` (the default loops over faces; override it with a
        vectorised form that gives the same result)."""
        return map_states(batch, self.run)


class ExpressionStage(Plugin, ABC):
    """Base class of expression stages (kind ``expression``): the expression of one view."""

    kind: ClassVar[str] = "expression"

    @abstractmethod
    def run(self, state: FitState) -> FitState:
        """The state with a new ``expression`` (camera and identity fixed)."""

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face of ``batch`` (the default loops over faces; override it with a
        vectorised form that gives the same result)."""
        return map_states(batch, self.run)


class IdentityStage(Plugin, ABC):
    """Base class of identity stages (kind ``identity``): one identity shared by every view."""

    kind: ClassVar[str] = "identity"

    @abstractmethod
    def run(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        """The states with one new ``identity`` (cameras and expressions fixed)."""

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face of ``batch``, each face a person of one view (the default loops
        over faces; override it with a vectorised form that gives the same result)."""
        return map_states(batch, lambda s: self.run([s])[0])


class RefineStage(Plugin, ABC):
    """Base class of refine stages (kind ``refine``): jointly improve cameras and coefficients."""

    kind: ClassVar[str] = "refine"

    @abstractmethod
    def run(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        """The states with new cameras, expressions and one shared identity.

        A stage that sets ``diagnostics["refine_converged"] = True`` lets the driver stop when the
        next contour stage keeps the correspondences (the fit is then a fixed point).
        """

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face of ``batch``, each face a person of one view (the default loops
        over faces; override it with a vectorised form that gives the same result)."""
        return map_states(batch, lambda s: self.run([s])[0])
