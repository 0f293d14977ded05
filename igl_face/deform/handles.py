"""Handles: the constraints every deformer shares.

A handle is a point of the mesh, either a vertex or a surface point (a face and barycentric
coordinates), with a target position and an optional weight. One ``Handles`` value describes the
whole set in array form, so that every deformer reads the same input:

- ``vertex_ids : (k,3) int64``: the indices of the three mesh vertices of each handle's point; a
  vertex handle repeats its vertex, ``(i, i, i)`` (positions are ``points(V)``; the handle JSON
  files keep their ``vertices`` key for these indices).
- ``bary : (k,3) float64``: barycentric weights over ``vertex_ids``, each row summing to 1; a vertex
  handle has ``(1, 0, 0)``. The handle's point on a mesh ``V`` is ``sum_j bary[:, j] V[vertex_ids[:, j]]``.
- ``targets : (k,3) float64``: where the points should go (the rest positions by default).
- ``weights : (k,) float64`` or ``None``: ``None`` means hard constraints; otherwise each handle is a
  soft constraint with that weight (methods declare the ``soft_handles`` capability).
- ``groups : (k,) int64``: a group label per handle (libigl selection labels: 0 fixed, 1..g handle
  groups that move together); ``0`` for all when unknown.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from igl_face.errors import HandleError


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True, order="C")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Handles:
    """A set of vertex or surface-point handles with targets, weights and group labels."""

    vertex_ids: np.ndarray
    bary: np.ndarray
    targets: np.ndarray
    weights: np.ndarray | None = None
    groups: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        v = np.asarray(self.vertex_ids)
        if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
            raise HandleError(f"handle vertices must have shape (k,3) with k >= 1, got {v.shape}")
        if not np.issubdtype(v.dtype, np.integer):
            raise HandleError("handle vertex indices must be integers")
        k = v.shape[0]
        b = _as_float(self.bary, (k, 3), "barycentric coordinates")
        if np.any(b < -1e-9) or np.any(np.abs(b.sum(axis=1) - 1.0) > 1e-9):
            raise HandleError("barycentric coordinates must be >= 0 and sum to 1 in each row")
        t = _as_float(self.targets, (k, 3), "targets")
        w = None
        if self.weights is not None:
            w = _as_float(self.weights, (k,), "weights")
            if np.any(w <= 0):
                raise HandleError("handle weights must be positive")
        g = np.zeros(k, np.int64) if self.groups is None else np.asarray(self.groups)
        if g.shape != (k,) or not np.issubdtype(g.dtype, np.integer):
            raise HandleError(f"handle groups must be (k,) integers, got shape {g.shape}")
        object.__setattr__(self, "vertex_ids", _ro(v.astype(np.int64)))
        object.__setattr__(self, "bary", _ro(b))
        object.__setattr__(self, "targets", _ro(t))
        object.__setattr__(self, "weights", None if w is None else _ro(w))
        object.__setattr__(self, "groups", _ro(g.astype(np.int64)))
        pts = [tuple(r) for r in np.where(self.bary > 0, self.vertex_ids, -1).tolist()]
        keyed = [(tuple(r), tuple(np.round(bb, 12))) for r, bb in zip(pts, self.bary.tolist(), strict=False)]
        if len(set(keyed)) != k:
            raise HandleError("duplicated handles: the same point is constrained twice")

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_vertices(
        cls,
        indices: object,
        targets: object,
        weights: object | None = None,
        groups: object | None = None,
    ) -> Handles:
        """Vertex handles: ``indices (k,) int``, ``targets (k,3) float``."""
        idx = np.asarray(indices)
        if idx.ndim != 1 or idx.size == 0:
            raise HandleError(f"handle indices must be a non-empty (k,) array, got shape {idx.shape}")
        if not np.issubdtype(idx.dtype, np.integer):
            raise HandleError("handle indices must be integers")
        vals, counts = np.unique(idx, return_counts=True)
        if (counts > 1).any():
            dup = vals[counts > 1]
            raise HandleError(f"duplicated handle vertices: {dup[:10].tolist()}")
        k = idx.size
        bary = np.zeros((k, 3))
        bary[:, 0] = 1.0
        return cls(np.repeat(idx[:, None], 3, axis=1), bary, targets, weights, groups)

    @classmethod
    def from_surface_points(
        cls,
        F: np.ndarray,
        face_ids: object,
        bary: object,
        targets: object,
        weights: object | None = None,
        groups: object | None = None,
    ) -> Handles:
        """Surface-point handles on faces ``F (m,3)``: ``face_ids (k,)``, ``bary (k,3)``."""
        fid = np.asarray(face_ids)
        if fid.ndim != 1 or not np.issubdtype(fid.dtype, np.integer):
            raise HandleError("face ids must be a (k,) integer array")
        if fid.size and (fid.min() < 0 or fid.max() >= len(F)):
            raise HandleError(f"face ids must lie in [0, {len(F)}), got [{fid.min()}, {fid.max()}]")
        return cls(np.asarray(F)[fid], bary, targets, weights, groups)

    @classmethod
    def at_rest(cls, V: np.ndarray, indices: object, groups: object | None = None) -> Handles:
        """Vertex handles whose targets are their rest positions in ``V``."""
        idx = np.asarray(indices)
        if idx.ndim != 1 or idx.size == 0:
            raise HandleError(f"handle indices must be a non-empty (k,) array, got shape {idx.shape}")
        if not np.issubdtype(idx.dtype, np.integer):
            raise HandleError(f"handle indices must be integers, got dtype {idx.dtype}")
        _check_range(idx, len(V))
        return cls.from_vertices(idx, np.asarray(V)[idx], groups=groups)

    @classmethod
    def load(cls, path: str | os.PathLike[str], V: np.ndarray, F: np.ndarray) -> Handles:
        """Read handles from JSON (``.json``) or a libigl selection file (``.dmat``)."""
        from igl_face.deform import handles_io

        if not isinstance(path, (str, os.PathLike)):
            raise HandleError(f"Handles.load: expected a file path, got {type(path).__name__}")
        return handles_io.read(os.fspath(path), V, F)

    def __repr__(self) -> str:
        n_vertex = int(self.is_vertex.sum())
        groups = np.unique(self.groups).tolist()
        kind = "hard" if self.weights is None else "soft"
        return (f"Handles(k={self.k}: {n_vertex} vertex, {self.k - n_vertex} surface-point; {kind}; "
                f"groups {groups[:8]}{'...' if len(groups) > 8 else ''})")

    # ---- derived ------------------------------------------------------------------------
    @property
    def vertices(self) -> np.ndarray:
        """Deprecated name of ``vertex_ids`` (vertex indices, not positions), kept for one release."""
        import warnings

        warnings.warn("Handles.vertices is deprecated: it holds vertex indices; use Handles.vertex_ids",
                      DeprecationWarning, stacklevel=2)
        return self.vertex_ids

    @property
    def k(self) -> int:
        return int(self.vertex_ids.shape[0])

    def __len__(self) -> int:
        return self.k

    @property
    def is_vertex(self) -> np.ndarray:
        """``(k,) bool``: which handles sit exactly on one vertex."""
        v = self.vertex_ids
        return (self.bary[:, 0] == 1.0) | ((v[:, 0] == v[:, 1]) & (v[:, 1] == v[:, 2]))

    @property
    def all_vertices(self) -> bool:
        return bool(self.is_vertex.all())

    @property
    def indices(self) -> np.ndarray:
        """``(k,) int64`` vertex index of each handle; only for vertex handles."""
        if not self.all_vertices:
            raise HandleError("these handles include surface points; they have no vertex indices")
        return self.vertex_ids[:, 0]

    @property
    def hard(self) -> bool:
        return self.weights is None

    def check(self, n_vertices: int, source: str = "handles") -> None:
        """Raise ``HandleError`` unless every handle vertex lies in ``[0, n_vertices)``."""
        _check_range(self.vertex_ids, n_vertices, source)

    def points(self, V: np.ndarray) -> np.ndarray:
        """``(k,3)``: where the handle points are on a mesh with vertices ``V (n,3)``."""
        V = np.asarray(V)
        return np.einsum("kj,kjd->kd", self.bary, V[self.vertex_ids])

    def constraint_matrix(self, n_vertices: int) -> sp.csr_matrix:
        """``C (k,n)`` sparse, with ``C @ V == points(V)``."""
        self.check(n_vertices)
        rows = np.repeat(np.arange(self.k), 3)
        return sp.csr_matrix(
            (self.bary.ravel(), (rows, self.vertex_ids.ravel())), shape=(self.k, n_vertices)
        )

    def save(self, path: str | os.PathLike[str], F: np.ndarray | None = None) -> None:
        """Write these handles as JSON (``igl-face-handles`` version 1), atomically; ``load`` reads it.

        With ``F (m,3)``, surface points on its faces are written as ``{"face", "bary"}``.
        """
        from igl_face.deform import handles_io

        handles_io.write(os.fspath(path), self, F)

    def transformed(self, V: np.ndarray, transforms: Mapping[int, object], *,
                    from_targets: bool = False) -> Handles:
        """New handles whose groups' targets are moved by ``{group: (4,4)}`` affine transforms.

        The transforms apply to the rest positions ``points(V)`` (``V (n,3)``), or with
        ``from_targets`` to the current targets; groups not named keep their targets.
        """
        P = np.array(self.targets if from_targets else self.points(V), dtype=np.float64)
        T = np.array(self.targets, dtype=np.float64)
        for g, M in transforms.items():
            sel = self._group(g)
            M = np.asarray(M, dtype=np.float64)
            if M.shape != (4, 4) or not np.isfinite(M).all():
                raise HandleError(f"group {g}'s transform must be a finite (4,4) matrix, got shape {M.shape}")
            T[sel] = P[sel] @ M[:3, :3].T + M[:3, 3]
        return self.with_targets(T)

    def translated(self, moves: Mapping[int, object]) -> Handles:
        """New handles with each group's targets translated by ``moves[group] (3,)``.

        The key ``-1`` moves every group not named otherwise (the command line's ``--move``).
        """
        t = np.array(self.targets)
        named = {int(g) for g in moves if int(g) != -1}
        for g, d in moves.items():
            d = np.asarray(d, np.float64)
            if d.shape != (3,) or not np.isfinite(d).all():
                raise HandleError(f"the move of group {g} must be 3 finite numbers, got {d!r}")
            sel = ~np.isin(self.groups, list(named)) if int(g) == -1 else self._group(g)
            t[sel] += d
        return self.with_targets(t)

    def _group(self, g: object) -> np.ndarray:
        sel = self.groups == int(g)  # type: ignore[call-overload]
        if not sel.any():
            raise HandleError(f"no handle is in group {g}; groups are {sorted(set(self.groups.tolist()))}")
        return sel

    def with_targets(self, targets: object) -> Handles:
        """The same handles with new targets ``(k,3)``."""
        return Handles(self.vertex_ids, self.bary, targets, self.weights, self.groups)

    def with_weights(self, weights: object | None) -> Handles:
        """The same handles with new weights (``None``: hard)."""
        return Handles(self.vertex_ids, self.bary, self.targets, weights, self.groups)

    def check_targets(self, targets: object) -> np.ndarray:
        """Validate a ``(k,3)`` target array for a solve; returns it as float64."""
        return _as_float(targets, (self.k, 3), "targets")


MAX_REACH = 1000.0
"""Targets farther than this many bounding-box diagonals from the mesh are refused (a typo, not a drag)."""


def check_reach(V: np.ndarray, targets: np.ndarray, source: str = "handles") -> None:
    """Raise ``HandleError`` if a target ``(k,3)`` lies more than ``MAX_REACH`` bounding-box
    diagonals of ``V (n,3)`` from the box's centre: such a target (1e300, a unit mix-up) gives an
    infinite or meaningless mesh rather than a deformation."""
    V = np.asarray(V, np.float64)
    lo, hi = V.min(axis=0), V.max(axis=0)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 squared: inf, refused below
        d = np.linalg.norm(np.asarray(targets, np.float64) - (lo + hi) / 2, axis=1)
    far = np.flatnonzero(~(d <= MAX_REACH * diag))
    if far.size:
        i = int(far[0])
        raise HandleError(f"{source}: target {i} is {d[i]:.3g} from the mesh, more than {MAX_REACH:g} "
                          f"times its size ({diag:.3g}); targets must be near the mesh")


def _as_float(a: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        x = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise HandleError(f"{what} must be numeric") from None
    if x.shape != shape:
        raise HandleError(f"{what} must have shape {shape}, got {x.shape}")
    if not np.isfinite(x).all():
        raise HandleError(f"{what} contain NaN or infinite values")
    return x


def _check_range(idx: np.ndarray, n: int, source: str = "handles") -> None:
    idx = np.asarray(idx)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise HandleError(
            f"{source}: vertex indices must lie in [0, {n}), got range [{idx.min()}, {idx.max()}]"
        )
