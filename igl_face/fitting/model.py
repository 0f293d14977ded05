"""The morphable face model: mean, identity basis, expression basis, landmarks and contours.

A shape is ``mean + identity_basis @ identity + expression_basis @ expression``, flattened as
``(x0, y0, z0, x1, ...)``. Bases are stored already scaled by their standard deviations, so that
identity (and PCA expression) coefficients are in units of standard deviations with prior
``N(0, I)``; ``identity_std`` keeps the scale for reference. Blendshape expressions have weights
bounded by ``expression_bounds`` (``[0, inf)`` by default) and no Gaussian prior.

Landmarks follow the ibug 68-point scheme: ``landmark_vertices[i]`` is the model vertex of ibug
point ``i + 1``, or ``-1`` where the point has no fixed vertex (the face contour). The contour
landmarks (ibug 1-8 on the face's right, 10-17 on its left) take vertices among
``contour_right`` / ``contour_left`` during fitting.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.landmarks import N_IBUG68
from igl_face.plugin import Plugin


def _ro(a: np.ndarray, dtype: type) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True, order="C")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class MorphableModel:
    """A linear 3D morphable face model (shapes only).

    Attributes
    ----------
    mean : (N,3) float64
    identity_basis : (3N,p) float64, columns scaled by ``identity_std``
    identity_std : (p,) float64
    expression_basis : (3N,q) float64 (q may be 0)
    expression_kind : "blendshapes" (bounded weights, no prior) or "pca" (N(0, I) prior)
    expression_bounds : (q,2) float64, lower and upper bound of each weight
    faces : (M,3) int64
    landmark_vertices : (68,) int64, -1 where the landmark has no fixed vertex
    contour_right, contour_left : (c,) int64 candidate vertices of each side's outline
    expression_names : names of the expression components
    name, units : descriptive
    symmetry : (N,) int64 or None, each vertex's mirror vertex
    texcoords : (N,2) float64 or None, each vertex's texture coordinates ``(u, v)`` in ``[0, 1]``,
        ``v`` growing downwards (texture row, eos's convention; an OBJ ``vt`` stores ``1 - v``)
    albedo : (N,3) float64 or None, the mean per-vertex colour (RGB in ``[0, 1]``), where the
        model has a colour model (the Basel Face Model)
    licence : the model's terms of use in one line ("" when unknown); outputs made from the model
        (fit.json, batch results) carry it, since most face models are non-commercial
    """

    mean: np.ndarray
    identity_basis: np.ndarray
    identity_std: np.ndarray
    expression_basis: np.ndarray
    faces: np.ndarray
    landmark_vertices: np.ndarray
    contour_right: np.ndarray
    contour_left: np.ndarray
    expression_kind: Literal["blendshapes", "pca"] = "blendshapes"
    expression_bounds: np.ndarray | None = None
    expression_names: tuple[str, ...] = ()
    name: str = "model"
    units: str = "mm"
    symmetry: np.ndarray | None = field(default=None, repr=False)
    texcoords: np.ndarray | None = field(default=None, repr=False)
    albedo: np.ndarray | None = field(default=None, repr=False)
    licence: str = ""

    def __post_init__(self) -> None:
        mean = _ro(self.mean, np.float64)
        if mean.ndim != 2 or mean.shape[1] != 3 or mean.shape[0] < 4:
            raise ModelError(f"model '{self.name}': mean must be (N,3), got {mean.shape}")
        n3 = mean.size
        ib = _ro(self.identity_basis, np.float64)
        eb = _ro(self.expression_basis, np.float64).reshape(n3, -1)
        if ib.ndim != 2 or ib.shape[0] != n3:
            raise ModelError(
                f"model '{self.name}': identity basis must be ({n3},p), got {ib.shape}"
            )
        std = _ro(self.identity_std, np.float64)
        if std.shape != (ib.shape[1],):
            raise ModelError(f"model '{self.name}': identity_std must be ({ib.shape[1]},)")
        q = eb.shape[1]
        if self.expression_kind not in ("blendshapes", "pca"):
            raise ModelError(f"model '{self.name}': unknown expression kind {self.expression_kind!r}")
        if self.expression_bounds is None:
            lo = 0.0 if self.expression_kind == "blendshapes" else -np.inf
            bounds = np.tile([lo, np.inf], (q, 1))
        else:
            bounds = np.asarray(self.expression_bounds, np.float64)
        if bounds.shape != (q, 2) or np.any(bounds[:, 0] > bounds[:, 1]):
            raise ModelError(f"model '{self.name}': expression_bounds must be ({q},2) with lo <= hi")
        F = _ro(self.faces, np.int64)
        n = mean.shape[0]
        if F.ndim != 2 or F.shape[1] != 3 or F.size == 0 or F.min() < 0 or F.max() >= n:
            raise ModelError(f"model '{self.name}': faces must be (M,3) indices in [0, {n})")
        lm = _ro(self.landmark_vertices, np.int64)
        if lm.shape != (N_IBUG68,) or lm.max() >= n or lm.min() < -1:
            raise ModelError(
                f"model '{self.name}': landmark_vertices must be (68,) in [-1, {n}), got "
                f"shape {lm.shape}"
            )
        cr, cl = _ro(self.contour_right, np.int64), _ro(self.contour_left, np.int64)
        for side, c in (("right", cr), ("left", cl)):
            if c.ndim != 1 or (c.size and (c.min() < 0 or c.max() >= n)):
                raise ModelError(f"model '{self.name}': contour_{side} must be (c,) in [0, {n})")
        names = tuple(self.expression_names) or tuple(f"expression-{i}" for i in range(q))
        if len(names) != q:
            raise ModelError(f"model '{self.name}': {len(names)} expression names for {q} components")
        for k, v in {
            "mean": mean, "identity_basis": ib, "identity_std": std, "expression_basis": eb, "faces": F,
            "landmark_vertices": lm, "contour_right": cr, "contour_left": cl,
            "expression_bounds": _ro(bounds, np.float64), "expression_names": names,
        }.items():
            object.__setattr__(self, k, v)
        if self.symmetry is not None:
            object.__setattr__(self, "symmetry", _ro(self.symmetry, np.int64))
        if self.texcoords is not None:
            uv = _ro(self.texcoords, np.float64)
            if uv.shape != (n, 2) or not np.isfinite(uv).all():
                raise ModelError(f"model '{self.name}': texcoords must be ({n},2) finite, got {uv.shape}")
            object.__setattr__(self, "texcoords", uv)
        if self.albedo is not None:
            alb = _ro(self.albedo, np.float64)
            if alb.shape != (n, 3) or not np.isfinite(alb).all():
                raise ModelError(f"model '{self.name}': albedo must be ({n},3) finite, got {alb.shape}")
            object.__setattr__(self, "albedo", alb)

    def __repr__(self) -> str:
        return (f"MorphableModel(name={self.name!r}, {self.n_vertices} vertices, {len(self.faces)} faces, "
                f"{self.n_identity} identity components, {self.n_expression} {self.expression_kind} "
                f"expressions, units={self.units!r})")

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``N``."""
        return int(self.mean.shape[0])

    @property
    def n_identity(self) -> int:
        """Number of identity components ``p``."""
        return int(self.identity_basis.shape[1])

    @property
    def n_expression(self) -> int:
        """Number of expression components ``q``."""
        return int(self.expression_basis.shape[1])

    def coefficients(
        self, identity: np.ndarray | None = None, expression: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Validated ``(identity (p,), expression (q,))``; missing ones are zero."""
        a = np.zeros(self.n_identity) if identity is None else np.asarray(identity, np.float64)
        e = np.zeros(self.n_expression) if expression is None else np.asarray(expression, np.float64)
        if a.shape != (self.n_identity,):
            raise ModelError(f"identity must be ({self.n_identity},), got {a.shape}")
        if e.shape != (self.n_expression,):
            raise ModelError(f"expression must be ({self.n_expression},), got {e.shape}")
        if not (np.isfinite(a).all() and np.isfinite(e).all()):
            raise ModelError("coefficients contain NaN or infinite values")
        return a, e

    def shape(
        self, identity: np.ndarray | None = None, expression: np.ndarray | None = None
    ) -> np.ndarray:
        """Vertices ``(N,3) float64`` of the shape with these coefficients."""
        a, e = self.coefficients(identity, expression)
        flat = self.mean.ravel() + self.identity_basis @ a
        if e.size:
            flat = flat + self.expression_basis @ e
        return flat.reshape(-1, 3)

    def instance(
        self, identity: np.ndarray | None = None, expression: np.ndarray | None = None
    ) -> ModelInstance:
        """A ``ModelInstance`` (model and coefficients)."""
        a, e = self.coefficients(identity, expression)
        return ModelInstance(self, a, e)

    def mesh(self, identity: np.ndarray | None = None, expression: np.ndarray | None = None):  # noqa: ANN201
        """The shape as a ``Mesh`` that carries its ``ModelInstance`` (for Face IK)."""
        from igl_face.mesh import Mesh

        inst = self.instance(identity, expression)
        return Mesh(inst.vertices, self.faces, instance=inst)


@dataclass(frozen=True, eq=False)
class ModelInstance:
    """A morphable model with one set of coefficients."""

    model: MorphableModel
    identity: np.ndarray
    expression: np.ndarray

    @property
    def vertices(self) -> np.ndarray:
        return self.model.shape(self.identity, self.expression)


class ModelLoader(Plugin, ABC):
    """Base class of model loader plugins (kind ``model``)."""

    kind: ClassVar[str] = "model"
    suffixes: ClassVar[tuple[str, ...]] = ()
    sources: ClassVar[Mapping[str, Mapping[str, Any]]] = {}
    """Files ``igl-face fetch-model NAME`` may download for this loader, by source name:
    ``{"base_url", "files": {name: sha256}, "sizes"?, "description"?, "licence"}``."""
    """File name endings this loader reads (and writes, where it has ``save``), e.g. ``(".npz",)``."""

    @abstractmethod
    def load(self) -> MorphableModel:
        """Read the model; raise ``ModelError`` naming the file and the problem if it cannot."""

    @classmethod
    def save(cls, model: MorphableModel, path: str | os.PathLike[str]) -> Path:
        """Write ``model`` in this loader's format (the loader that reads a format also writes it).

        Loaders of formats igl-face does not write (a vendor's files) keep this default.
        """
        raise ModelError(f"model plugin '{cls.name}' reads its format but cannot write it")
