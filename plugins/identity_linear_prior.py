"""Identity coefficients: maximum a posteriori under the PCA prior with Gaussian pixel noise.

With the cameras and expressions fixed the projection is linear in the identity, and the
posterior mode solves ``(sum_v J_v' J_v / sigma_v^2 + I) a = sum_v J_v' r_v / sigma_v^2``: the
linear shape-to-landmarks fitting of Aldrian and Smith ("Inverse Rendering of Faces with a 3D
Morphable Model", PAMI 2013), with every view of one person adding its own term (joint fitting).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from igl_face.fitting.batch_algebra import (
    NotVectorisable,
    Slots,
    batch_coefficient_system,
    batch_noise_pixels,
    batch_solve,
)
from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.solvers import coefficient_system
from igl_face.fitting.stages import IdentityStage
from igl_face.fitting.state import DEFAULT_NOISE, NOISE_SCHEMA, FitState, noise_pixels
from igl_face.plugin import Param


class LinearPrior(IdentityStage):
    """Identity by MAP under the PCA prior and a pixel-noise model, shared by every view.

    ``noise`` is the landmark noise as a fraction of the model's outer eye-corner distance (the
    regularisation weight is ``sigma^2``); ``noise_px`` fixes it in pixels instead.
    """

    name = "linear-prior"
    schema: ClassVar[dict[str, Param]] = dict(NOISE_SCHEMA)
    capabilities = frozenset({"multi_view", "prior"})

    def __init__(self, *, noise: float = DEFAULT_NOISE, noise_px: float | None = None) -> None:
        self.noise = noise
        self.noise_px = noise_px

    def run(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        model = states[0].model
        p = model.n_identity
        H = np.eye(p)
        g = np.zeros(p)
        for s in states:
            Hv, gv = coefficient_system(s, "identity", noise_pixels(s, self.noise, self.noise_px))
            H += Hv
            g += gv
        a = np.linalg.solve(H, g)
        return tuple(s.replace(identity=a) for s in states)

    def run_batch(self, batch: BatchState) -> BatchState:
        """``run`` on every face at once, each face its own person (the fixed landmarks' Hessian
        from the memoised Gram tensor of their missing-landmark pattern, batched solves)."""
        try:
            sl = Slots(batch)
        except NotVectorisable:
            return super().run_batch(batch)
        p = batch.model.n_identity
        H, g = batch_coefficient_system(batch, sl, "identity",
                                        batch_noise_pixels(batch, self.noise, self.noise_px))
        return batch.replace(identity=batch_solve(H + np.eye(p), g))
