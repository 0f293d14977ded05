"""A ``MorphableModel`` from the arrays of a PCA face model file, as the Basel Face Models store them.

The model loaders of file formats that hold a PCA model (a mean, an orthonormal basis and the
variance or standard deviation of each component; the Basel Face Model 2009 and 2017) read their
arrays and call ``pca_model``, which checks them, scales each basis by its standard deviations
(coefficients in units of standard deviations, prior ``N(0, I)``), converts the coordinates to
millimetres, orients the triangles outwards and attaches the landmark mapping and contours.

Units: the Basel Face Model 2009 stores micrometres (its mean face is about 150 000 units
across), the 2017 model millimetres. A mean whose bounding box is larger than 5000 units is taken
for micrometres and divided by 1000, bases and all; one below 500 for millimetres as it is.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.mapping import read_landmark_mapping, read_model_contours
from igl_face.fitting.model import MorphableModel


def find_model_file(path: str | os.PathLike[str] | None, what: str, hint: str) -> Path:
    """``path`` as a ``Path``, checked to be a file; ``ModelError`` naming it (and ``hint``) if not."""
    if path is None:
        raise ModelError(f"{what}: no model file given (path=...); {hint}")
    p = Path(path).expanduser()
    if not p.is_file():
        raise ModelError(f"{os.fspath(path)}: {what} file not found; {hint}")
    return p


def find_mapping_file(path: str | os.PathLike[str] | None, default: str, what: str) -> Path:
    """``path``, or ``bfm/<default>`` under ``IGL_FACE_DATA`` or the cache (``fetch-model bfm``)."""
    if path is not None:
        p = Path(path).expanduser()
        if not p.is_file():
            raise ModelError(f"{os.fspath(path)}: {what} file not found")
        return p
    from igl_face import data

    found = data.find(f"bfm/{default}")
    if found is None:
        searched = ", ".join(os.fspath(d / "bfm") for d in data.search_dirs())
        raise ModelError(f"the {what} file {default} is not installed (searched {searched}); run "
                         "`igl-face fetch-model bfm` or set IGL_FACE_DATA to a folder holding bfm/")
    return found


def _vector(a: object, name: str, src: str, length: int | None = None) -> np.ndarray:
    v = np.asarray(a)
    if v.dtype.kind not in "fiu":
        raise ModelError(f"{src}: {name} must be numeric, got dtype {v.dtype}")
    v = v.astype(np.float64).reshape(-1) if v.ndim == 2 and 1 in v.shape else v.astype(np.float64)
    if v.ndim != 1 or (length is not None and v.size != length):
        raise ModelError(f"{src}: {name} must be a vector of {length or 'n'} values, got shape {np.shape(a)}")
    if not np.isfinite(v).all():
        raise ModelError(f"{src}: {name} contains NaN or infinite values (corrupted?)")
    return v


def _basis(a: object, name: str, src: str, rows: int) -> np.ndarray:
    B = np.asarray(a)
    if B.dtype.kind not in "fiu" or B.ndim != 2 or B.shape[0] != rows:
        raise ModelError(f"{src}: {name} must be a ({rows}, k) numeric matrix, got shape {B.shape}")
    B = B.astype(np.float64)
    if not np.isfinite(B).all():
        raise ModelError(f"{src}: {name} contains NaN or infinite values (corrupted?)")
    return B


def _spread(a: object, name: str, src: str, k: int, squared: bool) -> np.ndarray:
    """Standard deviations from variances (``squared``) or standard deviations."""
    v = _vector(a, name, src, k)
    if np.any(v <= 0):
        raise ModelError(f"{src}: {name} must be positive (corrupted?)")
    return np.sqrt(v) if squared else v


def outward_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``F`` with its triangles' order reversed if their area-weighted mean normal points away from
    the viewer (a face model looks down +z)."""
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    nz = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    return F[:, ::-1].copy() if nz < 0 else F


def pca_model(
    *,
    src: str,
    name: str,
    mean: object,
    basis: object,
    spread: object,
    spread_is_variance: bool,
    faces: object,
    mapping: Path,
    contours: Path,
    expression: tuple[object, object, object] | None = None,
    colour: object = None,
    colour_scale: float = 1.0,
    max_components: int | None = None,
    licence: str = "",
) -> MorphableModel:
    """Check and assemble a PCA face model; every problem raises ``ModelError`` naming ``src``.

    Parameters
    ----------
    mean : (3N,) coordinates ``x0, y0, z0, x1, ...``; basis : (3N,p) orthonormal columns;
    spread : (p,) variances (``spread_is_variance``) or standard deviations
    faces : (M,3) or (3,M) vertex indices (0-based)
    mapping, contours : the eos landmark mapping (TOML) and contour (JSON) files
    expression : ``(mean (3N,), basis (3N,q), variances (q,))`` of a PCA expression model, or None;
        its mean is added to the shape mean, as eos does
    colour : (3N,) per-vertex RGB mean, divided by ``colour_scale`` into [0, 1] (the albedo)
    max_components : keep only the first components of each basis
    """
    mu = _vector(mean, "the shape mean", src)
    if mu.size % 3 or mu.size < 12:
        raise ModelError(f"{src}: the shape mean has {mu.size} values, not 3 per vertex")
    n = mu.size // 3
    B = _basis(basis, "the shape basis", src, mu.size)
    std = _spread(spread, "the shape variances" if spread_is_variance else "the shape deviations", src,
                  B.shape[1], spread_is_variance)
    Fa = np.asarray(faces)
    if Fa.ndim == 2 and Fa.shape[0] == 3 and Fa.shape[1] != 3:
        Fa = Fa.T
    if Fa.ndim != 2 or Fa.shape[1] != 3 or Fa.dtype.kind not in "iuf" or Fa.size == 0:
        raise ModelError(f"{src}: the triangles must be an (M,3) index array, got shape {np.shape(faces)}")
    F = Fa.astype(np.int64)
    if Fa.dtype.kind == "f" and not np.array_equal(F, Fa):
        raise ModelError(f"{src}: the triangle indices are not integers")
    if F.min() < 0 or F.max() >= n:
        raise ModelError(f"{src}: triangle indices must lie in [0, {n}), got [{F.min()}, {F.max()}]")
    if max_components is not None:
        B, std = B[:, :max_components], std[:max_components]
    E = np.zeros((mu.size, 0))
    if expression is not None:
        emu = _vector(expression[0], "the expression mean", src, mu.size)
        E = _basis(expression[1], "the expression basis", src, mu.size)
        estd = _spread(expression[2], "the expression variances", src, E.shape[1], True)
        if max_components is not None:
            E, estd = E[:, :max_components], estd[:max_components]
        mu = mu + emu
        E *= estd
    albedo = None
    if colour is not None:
        rgb = _vector(colour, "the colour mean", src, mu.size) / colour_scale
        albedo = np.clip(rgb, 0.0, 1.0).reshape(n, 3)
    extent = float(np.ptp(mu.reshape(n, 3), axis=0).max())
    scale = 1e-3 if extent > 5000 else 1.0
    V = (mu * scale).reshape(n, 3)
    F = outward_faces(V, F)
    lm = read_landmark_mapping(mapping, n)
    right, left = read_model_contours(contours, n)
    B *= std * scale  # in place: the basis of a large model is hundreds of megabytes
    E *= scale
    return MorphableModel(
        mean=V, identity_basis=B, identity_std=std * scale, expression_basis=E,
        expression_kind="pca", faces=F, landmark_vertices=lm, contour_right=right, contour_left=left,
        name=name, units="mm", albedo=albedo, licence=licence,
    )


__all__ = ["find_mapping_file", "find_model_file", "outward_faces", "pca_model"]
