"""The fitter's state and its stage kinds: camera, contour, expression, identity, refine.

A fit is a list of stages run by coordinate descent (``igl_face.fitting``). Each stage is a plugin
of its kind: it reads a ``FitState`` and returns a new one, never mutating its input and never
calling another stage. Camera, contour and expression stages work on one view; identity and refine
stages take every view of one person at once (``Sequence[FitState]``), since they share the
identity.

The energy all stages descend (per view, ``sigma`` the landmark noise in pixels) is

    E = sum_i w_i ||P(m_i(a, e)) - l_i||^2 / sigma^2 + ||a||^2 + prior(e)

with ``P`` the camera, ``m_i`` the model point in correspondence with landmark ``l_i``, ``a`` the
identity and ``e`` the expression coefficients: the maximum a posteriori estimate under the
model's PCA prior and Gaussian pixel noise (Blanz and Vetter 1999; Aldrian and Smith 2013).

``FitCache`` holds what every fit of one model needs (the basis rows of the vertices that can be
in correspondence, the vertices that can lie on the projected outline), computed once per model.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import weakref
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from scipy.linalg.lapack import dposv as _posv

from igl_face.camera import Camera
from igl_face.model import CONTOUR_LEFT, CONTOUR_RIGHT, N_LANDMARKS, MorphableModel
from igl_face.plugin import Plugin

DEFAULT_NOISE = 0.03
"""Landmark noise (standard deviation, per image axis) as a fraction of the model's outer
eye-corner distance: about 2.8 mm on the Surrey Face Model, 4 px when the eyes are 130 px apart."""

EYE_CORNERS = (36, 45)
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


# ---- stage kinds ----------------------------------------------------------------------------
class CameraStage(Plugin, ABC):
    """Base class of camera stages (kind ``camera``): estimate the camera of one view."""

    kind: ClassVar[str] = "camera"

    @abstractmethod
    def run(self, state: FitState) -> FitState:
        """The state with a new ``camera`` fitted to the active correspondences."""


class ContourStage(Plugin, ABC):
    """Base class of contour stages (kind ``contour``): correspondences of the outline landmarks."""

    kind: ClassVar[str] = "contour"

    @abstractmethod
    def run(self, state: FitState) -> FitState:
        """The state with new ``correspondences``/``weights`` for ibug 1-8 and 10-17."""


class ExpressionStage(Plugin, ABC):
    """Base class of expression stages (kind ``expression``): the expression of one view."""

    kind: ClassVar[str] = "expression"

    @abstractmethod
    def run(self, state: FitState) -> FitState:
        """The state with a new ``expression`` (camera and identity fixed)."""


class IdentityStage(Plugin, ABC):
    """Base class of identity stages (kind ``identity``): one identity shared by every view."""

    kind: ClassVar[str] = "identity"

    @abstractmethod
    def run(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        """The states with one new ``identity`` (cameras and expressions fixed)."""


class RefineStage(Plugin, ABC):
    """Base class of refine stages (kind ``refine``): jointly improve cameras and coefficients."""

    kind: ClassVar[str] = "refine"

    @abstractmethod
    def run(self, states: Sequence[FitState]) -> tuple[FitState, ...]:
        """The states with new cameras, expressions and one shared identity.

        A stage that sets ``diagnostics["refine_converged"] = True`` lets the driver stop when the
        next contour stage keeps the correspondences (the fit is then a fixed point).
        """


# ---- per-model precomputation ---------------------------------------------------------------
class FitCache:
    """Per-model data for fitting: the bases as per-vertex rows, memoised Gram tensors, outline
    candidates.

    Attributes
    ----------
    vertices : (N,) int64 model vertex ids of the rows (every vertex, in order)
    row_of : (N,) int64, each vertex's row
    mean : (N,3), identity : (N,3,p), expression : (N,3,q) float64, the model's arrays as rows;
    coefficients : (N,3,p+q) the identity and expression bases side by side
    contour_right, contour_left : (c,) int64 rows of the contour candidates
    outline : (h,) int64 rows of the vertices that can lie on the projected convex hull
    outline_by_view : ``{(yaw, pitch): rows}`` the same per 10-degree viewing direction
    eye_distance : float, outer eye-corner distance of the mean (model units)
    """

    def __init__(self, model: MorphableModel) -> None:
        lm = model.landmark_vertices
        ids = np.arange(model.n_vertices)
        row_of = ids
        self.model = weakref.ref(model)
        self.vertices = ids
        self.row_of = row_of
        n3 = model.n_vertices
        self.mean = np.ascontiguousarray(model.mean[ids])
        self.identity = np.ascontiguousarray(model.identity_basis.reshape(n3, 3, -1)[ids])
        self.expression = np.ascontiguousarray(model.expression_basis.reshape(n3, 3, -1)[ids])
        self.coefficients = np.ascontiguousarray(np.concatenate([self.identity, self.expression], axis=2))
        self.contour_right = row_of[model.contour_right]
        self.contour_left = row_of[model.contour_left]
        self._grams: dict[bytes, np.ndarray] = {}
        self._contour_mask = np.zeros(N_LANDMARKS, bool)
        self._contour_mask[contour_landmarks()] = True
        a, b = lm[list(EYE_CORNERS)]
        if a >= 0 and b >= 0:
            self.eye_distance = float(np.linalg.norm(model.mean[a] - model.mean[b]))
        else:
            self.eye_distance = 0.4 * float(np.ptp(model.mean[:, 0]))

    @functools.cached_property
    def outline_by_view(self) -> dict[tuple[int, int], np.ndarray]:
        """``outline_candidates_by_view`` of the model as rows (built on first use: it costs about
        a second and only the convex-hull contour needs it)."""
        model = self.model()
        return {k: self.row_of[v] for k, v in outline_candidates_by_view(model).items()}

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


OUTLINE_YAWS = tuple(range(-70, 71, 10))
OUTLINE_PITCHES = tuple(range(-40, 41, 10))


def outline_candidates_by_view(
    model: MorphableModel, n_components: int = 5, spread: float = 2.5
) -> dict[tuple[int, int], np.ndarray]:
    """Vertices that can lie on the convex hull of the projected model, per viewing direction.

    For each ``(yaw, pitch)`` on a 10-degree grid (``OUTLINE_YAWS`` x ``OUTLINE_PITCHES``), the
    union of the hull vertices of the orthographic projections of the mean, of the mean moved
    ``spread`` standard deviations along each of the first identity components and of each
    expression, seen from that direction and its grid neighbours (roll does not change which
    vertices are extreme). Returns ``{(yaw, pitch): (h,) int64}`` sorted vertex ids.
    """
    import cv2

    from igl_face.camera import rotation_from_euler

    n = model.n_vertices
    shapes = [model.mean]
    for j in range(min(n_components, model.n_identity)):
        d = model.identity_basis[:, j].reshape(n, 3)
        shapes += [model.mean + spread * d, model.mean - spread * d]
    for j in range(model.n_expression):
        shapes.append(model.mean + model.expression_basis[:, j].reshape(n, 3))
    hulls: dict[tuple[int, int], set[int]] = {}
    for y in OUTLINE_YAWS:
        for p in OUTLINE_PITCHES:
            Rt = rotation_from_euler(y, p, 0.0)[:2].T
            ids: set[int] = set()
            for S in shapes:
                ids.update(cv2.convexHull((S @ Rt).astype(np.float32), returnPoints=False).ravel().tolist())
            hulls[y, p] = ids
    out = {}
    for y, p in hulls:
        ids = set()
        for dy in (-10, 0, 10):
            for dp in (-10, 0, 10):
                ids |= hulls.get((y + dy, p + dp), set())
        out[y, p] = np.array(sorted(ids), dtype=np.int64)
    return out


def outline_candidates(model: MorphableModel) -> np.ndarray:
    """``(h,) int64``: every vertex of ``outline_candidates_by_view``, sorted."""
    return np.unique(np.concatenate(list(outline_candidates_by_view(model).values())))


# ---- helpers shared by the stages -----------------------------------------------------------
def outline_rows(cache: FitCache, camera: Camera) -> np.ndarray:
    """Compact rows of the outline candidates for this camera's viewing direction (all of them
    outside the precomputed range)."""
    yaw, pitch, _ = camera.euler_angles
    key = (round(yaw / 10.0) * 10, round(pitch / 10.0) * 10)
    return cache.outline_by_view.get(key, cache.outline)


def noise_pixels(state: FitState, noise: float, noise_px: float | None = None) -> float:
    """The landmark noise standard deviation in pixels: ``noise_px`` if given, else ``noise``
    (a fraction of the model's eye-corner distance) times the camera's pixels per model unit."""
    if noise_px is not None:
        return float(noise_px)
    scale = state.camera.depth_scale if state.camera is not None else 1.0
    return float(noise) * fit_cache(state.model).eye_distance * scale


def contour_landmarks() -> np.ndarray:
    """``(16,) int64``: the 0-based ibug indices of the face-outline landmarks (1-8, 10-17)."""
    return np.concatenate([CONTOUR_RIGHT, CONTOUR_LEFT])


def fixed_correspondences(model: MorphableModel) -> np.ndarray:
    """``(68,) int64``: the model's fixed landmark vertices, -1 for the contour and unmapped ones."""
    return np.array(model.landmark_vertices, dtype=np.int64)


def bounded_least_squares(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray | None = None
) -> np.ndarray:
    """Minimise ``x.H.x / 2 - g.x`` subject to ``lo <= x <= hi`` (primal active set).

    Parameters
    ----------
    H : (q,q) float64 symmetric positive definite, g : (q,) float64
    lo, hi : (q,) float64 bounds (may be infinite), x0 : (q,) feasible start or None

    Returns ``x : (q,) float64``. Small problems (a few dozen variables) are solved exactly.
    """
    if g.size == 0:
        return np.zeros(0)
    x = np.clip(np.zeros(g.size) if x0 is None else np.asarray(x0, np.float64), lo, hi)
    if g.size <= 16:
        f = [np.asarray(v, np.float64).tolist() for v in (H, g, lo, hi)]
        return np.array(_active_set_small(*f, x.tolist()))
    return _active_set(np.ascontiguousarray(H, np.float64), np.ascontiguousarray(g, np.float64),
                       np.ascontiguousarray(lo, np.float64), np.ascontiguousarray(hi, np.float64), x)


def _active_set(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> np.ndarray:
    q = g.size
    fixed = (x <= lo) | (x >= hi)
    for _ in range(4 * q + 4):
        free = ~fixed
        y = x.copy()
        if free.any():
            Hf = H[free]
            y[free] = spd_solve(Hf[:, free], g[free] - Hf[:, fixed] @ x[fixed])
        out = free & ((y < lo) | (y > hi))
        if not out.any():
            x = y
            grad = H @ x - g
            release = fixed & (((x <= lo) & (grad < 0)) | ((x >= hi) & (grad > 0)))
            if not release.any():
                return x
            fixed[int(np.argmax(np.where(release, np.abs(grad), -1.0)))] = False
        else:
            d = y - x
            st = np.full(q, np.inf)
            st[out] = np.where(y[out] < lo[out], lo[out] - x[out], hi[out] - x[out]) / d[out]
            j = int(np.argmin(st))
            x = np.minimum(np.maximum(x + st[j] * d, lo), hi)
            x[j] = lo[j] if y[j] < x[j] else hi[j]
            fixed[j] = True
    return x


def _active_set_small(H: list, g: list, lo: list, hi: list, x: list) -> list:
    """``_active_set`` on Python floats: for a few variables each numpy call would cost more than
    the arithmetic."""
    q = len(g)
    rq = range(q)
    fixed = [x[i] <= lo[i] or x[i] >= hi[i] for i in rq]
    for _ in range(4 * q + 4):
        fi = [i for i in rq if not fixed[i]]
        xi = [j for j in rq if fixed[j]]
        y = list(x)
        if fi:
            b = []
            for i in fi:
                Hi, v = H[i], g[i]
                for j in xi:
                    v -= Hi[j] * x[j]
                b.append(v)
            for i, v in zip(fi, _solve_small([[H[i][j] for j in fi] for i in fi], b), strict=True):
                y[i] = v
        t, j = math.inf, -1
        for i in fi:
            d = y[i] - x[i]
            if d < 0:
                st = (lo[i] - x[i]) / d
            elif d > 0:
                st = (hi[i] - x[i]) / d
            else:
                continue
            if st < t:
                t, j = st, i
        if t >= 1.0:
            x = y
            best, jr = -1.0, -1
            for i in xi:
                Hi, gi = H[i], -g[i]
                for m in rq:
                    gi += Hi[m] * x[m]
                if ((x[i] <= lo[i] and gi < 0) or (x[i] >= hi[i] and gi > 0)) and abs(gi) > best:
                    best, jr = abs(gi), i
            if jr < 0:
                return x
            fixed[jr] = False
        else:
            x = [min(max(x[i] + t * (y[i] - x[i]), lo[i]), hi[i]) for i in rq]
            x[j] = lo[j] if y[j] < x[j] else hi[j]
            fixed[j] = True
    return x


def _solve_small(A: list, b: list) -> list:
    """Solve ``A x = b`` (small, symmetric positive definite) by Cholesky on Python floats; LU by
    numpy if the factorisation breaks down."""
    n = len(b)
    Lf = [[0.0] * n for _ in range(n)]
    for i in range(n):
        Li, Ai = Lf[i], A[i]
        for j in range(i + 1):
            Lj = Lf[j]
            v = Ai[j]
            for k in range(j):
                v -= Li[k] * Lj[k]
            if i == j:
                if v <= 0.0:
                    return np.linalg.solve(np.array(A), np.array(b)).tolist()
                Li[i] = math.sqrt(v)
            else:
                Li[j] = v / Lj[j]
    z = list(b)
    for i in range(n):
        Li, v = Lf[i], z[i]
        for k in range(i):
            v -= Li[k] * z[k]
        z[i] = v / Li[i]
    for i in range(n - 1, -1, -1):
        v = z[i]
        for k in range(i + 1, n):
            v -= Lf[k][i] * z[k]
        z[i] = v / Lf[i][i]
    return z


def spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a small symmetric positive definite ``A (n,n)``, ``b (n,)`` or ``(n,m)``
    (LAPACK ``posv``, with little call overhead; LU when ``A`` is not positive definite)."""
    _, x, info = _posv(A, b)
    if info != 0:
        return np.linalg.solve(A, b)
    return x


def coefficient_system(state: FitState, block: str, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations of one coefficient block with everything else fixed.

    For ``block`` ``"identity"`` (``x = a``) or ``"expression"`` (``x = e``), the data term
    ``sum_i w_i ||M (m0_i + B_i x) + t - l_i||^2 / sigma^2`` equals ``x.H.x - 2 g.x + const``,
    where ``m0`` is the shape without that block and ``M, t`` the camera. Returns ``H (n,n)`` and
    ``g (n,)``; the caller adds its prior.
    """
    cache = fit_cache(state.model)
    idx = state.active
    rows = cache.row_of[state.correspondences[idx]]
    if block == "identity":
        B = cache.identity[rows]
        base = cache.mean[rows]
        if state.expression.size:
            base = base + cache.expression[rows] @ state.expression
    else:
        B = cache.expression[rows]
        base = cache.mean[rows] + cache.identity[rows] @ state.identity
    cam = state.camera
    M = cam.matrix
    y = (state.landmarks[idx] - base @ M.T - cam.translation) * (state.weights[idx] / sigma**2)[:, None]
    g = B.reshape(-1, B.shape[2]).T @ (y @ M).ravel()
    if block == "identity":
        return cache.identity_hessian(state, M, sigma), g
    J = np.matmul(M, B) * (np.sqrt(state.weights[idx]) / sigma)[:, None, None]
    J = J.reshape(-1, J.shape[2])
    return J.T @ J, g
