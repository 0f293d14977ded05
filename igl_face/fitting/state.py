"""The fitter's state (``FitState``, one per view) and the per-model cache every fit shares (``FitCache``).

``FitCache`` holds the basis rows of the vertices that can be in correspondence and the outline
candidates, computed once per model; ``noise_pixels`` turns the landmark noise into pixels.
"""

from __future__ import annotations

import dataclasses
import functools
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igl_face.fitting.camera import Camera
from igl_face.fitting.landmarks import LEFT_EYE_OUTER, N_IBUG68, RIGHT_EYE_OUTER
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.outline import contour_landmarks, outline_candidates_by_view
from igl_face.plugin import Param

DEFAULT_NOISE = 0.03
"""Landmark noise (standard deviation, per image axis) as a fraction of the model's outer
eye-corner distance: about 2.8 mm on the Surrey Face Model, 4 px when the eyes are 130 px apart."""

NOISE_SCHEMA = {
    "noise": Param(float, "landmark noise (standard deviation) as a fraction of the outer eye-corner "
                   "distance", low=0.0, low_open=True, high=1.0),
    "noise_px": Param(float, "landmark noise in pixels, instead of noise (none: from noise)",
                      low=0.0, low_open=True, optional=True),
}
"""The landmark-noise parameters of the stages that weigh landmarks against the prior."""

EYE_CORNERS = (RIGHT_EYE_OUTER, LEFT_EYE_OUTER)
"""0-based ibug indices of the outer eye corners (ibug 37 and 46)."""


@dataclass(frozen=True, eq=False)
class FitState:
    """One view during a fit. Arrays are never modified in place; stages return new states.

    Attributes
    ----------
    model : the morphable model
    landmarks : (68,2) float64 pixels, NaN rows where a landmark is missing
    image_size : (w, h) pixels, or None when unknown
    camera : the current camera, None before the first camera stage
    identity : (p,) float64, expression : (q,) float64
    correspondences : (68,) int64, the model vertex of each landmark, -1 where none
    weights : (68,) float64, weight of each landmark in the energy (0 where unused)
    iteration : the driver's iteration counter
    diagnostics : what the last stages report (plain JSON-ready values)
    """

    model: MorphableModel
    landmarks: np.ndarray
    image_size: tuple[int, int] | None
    camera: Camera | None
    identity: np.ndarray
    expression: np.ndarray
    correspondences: np.ndarray
    weights: np.ndarray
    iteration: int = 0
    diagnostics: Mapping[str, Any] = field(default_factory=dict)

    def replace(self, **changes: Any) -> FitState:
        """A copy with some fields changed (``dataclasses.replace`` without re-running the
        constructor, which costs more than a stage's arithmetic)."""
        unknown = changes.keys() - _FIT_STATE_FIELDS
        if unknown:
            raise TypeError(f"FitState has no field(s) {sorted(unknown)}")
        new = object.__new__(FitState)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(changes)
        return new

    @property
    def active(self) -> np.ndarray:
        """``(k,) int64``: landmarks that take part in the energy (a vertex, a weight, a position)."""
        return np.flatnonzero((self.correspondences >= 0) & (self.weights > 0))


_FIT_STATE_FIELDS = frozenset(f.name for f in dataclasses.fields(FitState))


# ---- per-model precomputation ---------------------------------------------------------------
class FitCache:
    """Per-model data for fitting: the bases as per-vertex rows, memoised Gram tensors, outline
    candidates.

    Only the vertices a landmark can be in correspondence with get rows: the fixed landmark
    vertices and the contour candidates, and the outline candidates once a stage asks for them
    (``outline_by_view``, appended after the others, so that rows once given never change). A fit
    therefore touches a few hundred rows of the bases however large the model (the Basel Face
    Model: 53 490 vertices, 199 components), and the full shape is built once, at the end.

    Attributes
    ----------
    vertices : (r,) int64 model vertex id of each row
    row_of : (N,) int64, each vertex's row, -1 for a vertex without one
    mean : (r,3), identity : (r,3,p), expression : (r,3,q) float64, the model's arrays as rows;
    coefficients : (r,3,p+q) the identity and expression bases side by side
    contour_right, contour_left : (c,) int64 rows of the contour candidates
    outline : (h,) int64 rows of the vertices that can lie on the projected convex hull
    outline_by_view : ``{(yaw, pitch): rows}`` the same per 10-degree viewing direction
    eye_distance : float, outer eye-corner distance of the mean (model units)
    """

    def __init__(self, model: MorphableModel) -> None:
        lm = model.landmark_vertices
        self.model = weakref.ref(model)
        self.vertices = np.zeros(0, np.int64)
        self.row_of = np.full(model.n_vertices, -1, np.int64)
        p, q = model.n_identity, model.n_expression
        self.mean = np.zeros((0, 3))
        self.identity = np.zeros((0, 3, p))
        self.expression = np.zeros((0, 3, q))
        self.coefficients = np.zeros((0, 3, p + q))
        self.add_vertices(np.concatenate([lm[lm >= 0], model.contour_right, model.contour_left]))
        self.contour_right = self.row_of[model.contour_right]
        self.contour_left = self.row_of[model.contour_left]
        self._grams: dict[bytes, np.ndarray] = {}
        self._contour_mask = np.zeros(N_IBUG68, bool)
        self._contour_mask[contour_landmarks()] = True
        a, b = lm[list(EYE_CORNERS)]
        if a >= 0 and b >= 0:
            self.eye_distance = float(np.linalg.norm(model.mean[a] - model.mean[b]))
        else:
            self.eye_distance = 0.4 * float(np.ptp(model.mean[:, 0]))

    def add_vertices(self, vertices: np.ndarray) -> np.ndarray:
        """Give rows to ``vertices (k,) int`` that have none (appended: existing rows keep their
        index); returns the rows of ``vertices``."""
        v = np.asarray(vertices, np.int64).ravel()
        new = np.unique(v[self.row_of[v] < 0])
        if new.size:
            model = self.model()
            n = model.n_vertices
            start = self.vertices.size
            self.vertices = np.concatenate([self.vertices, new])
            self.row_of[new] = np.arange(start, start + new.size)
            ident = model.identity_basis.reshape(n, 3, -1)[new]
            expr = model.expression_basis.reshape(n, 3, -1)[new]
            self.mean = np.ascontiguousarray(np.concatenate([self.mean, model.mean[new]]))
            self.identity = np.ascontiguousarray(np.concatenate([self.identity, ident]))
            self.expression = np.ascontiguousarray(np.concatenate([self.expression, expr]))
            self.coefficients = np.ascontiguousarray(
                np.concatenate([self.coefficients, np.concatenate([ident, expr], axis=2)]))
        return self.row_of[v]

    @functools.cached_property
    def outline_by_view(self) -> dict[tuple[int, int], np.ndarray]:
        """``outline_candidates_by_view`` of the model as rows (built on first use: it costs about
        a second and only the convex-hull contour needs it)."""
        model = self.model()
        return {k: self.add_vertices(v) for k, v in outline_candidates_by_view(model).items()}

    @functools.cached_property
    def outline(self) -> np.ndarray:
        """``(h,) int64`` rows of every outline candidate."""
        return np.unique(np.concatenate(list(self.outline_by_view.values())))

    def points(self, rows: np.ndarray, identity: np.ndarray, expression: np.ndarray) -> np.ndarray:
        """``(k,3)`` model points of ``rows`` for these coefficients."""
        k = rows.size
        P = self.mean[rows] + (self.identity[rows].reshape(3 * k, -1) @ identity).reshape(k, 3)
        if expression.size:
            P += (self.expression[rows].reshape(3 * k, -1) @ expression).reshape(k, 3)
        return P


    def gram(self, rows: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``(3,3,p,p)``: ``G[a,b] = sum_i w_i B_i[a]' B_i[b]`` over ``rows``, memoised.

        With it the identity block of the normal equations for any camera matrix ``M (2,3)`` is
        ``sum_ab (M'M)_ab G[a,b]``, a few thousand operations instead of a product of ``(2k,p)``
        Jacobians.
        """
        key = rows.tobytes() + w.tobytes()
        G = self._grams.get(key)
        if G is None:
            X = (self.identity[rows] * np.sqrt(w)[:, None, None]).reshape(rows.size, -1)
            p = X.shape[1] // 3
            G = np.ascontiguousarray((X.T @ X).reshape(3, p, 3, p).transpose(0, 2, 1, 3))
            if len(self._grams) > 256:
                self._grams.clear()
            self._grams[key] = G
        return G

    def coefficient_gram(self, rows: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``(9, c*c)``, ``c = p + q``: ``gram`` of the identity and expression bases together,
        flattened so that ``(M'M).ravel() @ G`` is the coefficient block of the normal equations."""
        key = b"c" + rows.tobytes() + w.tobytes()
        G = self._grams.get(key)
        if G is None:
            X = (self.coefficients[rows] * np.sqrt(w)[:, None, None]).reshape(rows.size, -1)
            c = X.shape[1] // 3
            G = np.ascontiguousarray((X.T @ X).reshape(3, c, 3, c).transpose(0, 2, 1, 3).reshape(9, c * c))
            if len(self._grams) > 256:
                self._grams.clear()
            self._grams[key] = G
        return G

    def split_rows(self, state: FitState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(idx, rows, outline)`` of the active landmarks: landmark indices, rows, and a
        mask of the outline landmarks (whose vertices change between iterations)."""
        idx = state.active
        return idx, self.row_of[state.correspondences[idx]], self._contour_mask[idx]

    def identity_hessian(self, state: FitState, M: np.ndarray, sigma: float) -> np.ndarray:
        """``(p,p)``: ``sum_i w_i (M B_i)'(M B_i) / sigma^2`` over the active landmarks of ``state``.

        The fixed landmarks go through the memoised ``gram``; the outline landmarks, whose vertices
        change, are summed directly.
        """
        idx, rows, outline = self.split_rows(state)
        w = state.weights[idx]
        fixed = ~outline
        G = self.gram(rows[fixed], w[fixed])
        p = G.shape[2]
        H = ((M.T @ M).ravel() @ G.reshape(9, p * p)).reshape(p, p)
        if outline.any():
            J = np.matmul(M, self.identity[rows[outline]]) * np.sqrt(w[outline])[:, None, None]
            J = J.reshape(-1, J.shape[2])
            H = H + J.T @ J
        return H / (sigma * sigma)


_CACHES: weakref.WeakKeyDictionary[MorphableModel, FitCache] = weakref.WeakKeyDictionary()


def fit_cache(model: MorphableModel) -> FitCache:
    """The ``FitCache`` of ``model``, built on first use and kept while the model lives."""
    c = _CACHES.get(model)
    if c is None:
        c = _CACHES[model] = FitCache(model)
    return c


def noise_pixels(state: FitState, noise: float, noise_px: float | None = None) -> float:
    """The landmark noise standard deviation in pixels: ``noise_px`` if given, else ``noise``
    (a fraction of the model's eye-corner distance) times the camera's pixels per model unit."""
    if noise_px is not None:
        return float(noise_px)
    scale = state.camera.depth_scale if state.camera is not None else 1.0
    return float(noise) * fit_cache(state.model).eye_distance * scale
