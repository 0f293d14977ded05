"""Morphable models in igl-face's own ``.npz`` format; any model converts to it.

``NpzModel.save(model, path)`` writes the format (``igl_face.fitting.model_io.save_model_npz``;
``igl-face convert-model sfm out.npz`` on the command line); ``NpzModel(path=...).load()`` reads it.
A NumPy ``.npz`` archive (no pickled objects) with these arrays, ``N`` vertices, ``p`` identity and
``q`` expression components:

==================== ============ =========================================================
key                  shape        contents
==================== ============ =========================================================
format               ()  str      ``"igl-face-model"``
format_version       ()  int      ``1``
name, units          ()  str      descriptive (``units`` usually ``"mm"``)
mean                 (N,3) float  mean shape
identity_basis       (3N,p) float identity basis, columns already scaled by ``identity_std``,
                                  rows ordered ``x0, y0, z0, x1, ...``
identity_std         (p,) float   standard deviation of each identity component (> 0)
expression_basis     (3N,q) float expression basis (``q`` may be 0): blendshape deformations,
                                  or a PCA basis scaled by its standard deviations
expression_kind      ()  str      ``"blendshapes"`` (bounded weights) or ``"pca"`` (N(0, I))
expression_bounds    (q,2) float  lower and upper bound of each expression weight (inf allowed)
expression_names     (q,) str     name of each expression component
faces                (M,3) int    triangles, 0-based vertex indices
landmark_vertices    (68,) int    vertex of each ibug-68 landmark, -1 where none is fixed
contour_right        (c,) int     candidate vertices of the face's right outline (ibug 1-8)
contour_left         (c,) int     candidate vertices of the face's left outline (ibug 10-17)
symmetry             (N,) int     optional: each vertex's mirror vertex
texcoords            (N,2) float  optional: each vertex's texture coordinates (u, v in [0, 1],
                                  v growing downwards as texture rows)
albedo               (N,3) float  optional: mean per-vertex colour, RGB in [0, 1]
licence              ()  str      optional: the model's terms of use, in one line
==================== ============ =========================================================

Floats may be stored as float32 or float64 and integers as any integer type; they are read as
float64 and int64. Coefficients of the loaded model are in units of standard deviations.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from pathlib import Path
from typing import ClassVar

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.model import ModelLoader, MorphableModel
from igl_face.plugin import Param

FORMAT = "igl-face-model"
SUPPORTED_VERSIONS = (1,)
_FLOAT = ("mean", "identity_basis", "identity_std", "expression_basis", "expression_bounds")
_INT = ("faces", "landmark_vertices", "contour_right", "contour_left")
_TEXT = ("name", "units", "expression_kind")
_UNREADABLE = (OSError, ValueError, EOFError, KeyError, RuntimeError, zipfile.BadZipFile, zlib.error)
_REQUIRED = ("format", "format_version", *_TEXT, *_FLOAT, *_INT, "expression_names")


def read_model_npz(path: str | os.PathLike[str]) -> MorphableModel:
    """Read a model in the igl-face ``.npz`` format; ``ModelError`` naming the file if it is bad."""
    from igl_face.files import check_input_file

    p = os.fspath(path)
    if not os.path.lexists(p):
        raise ModelError(f"{p}: model file not found")
    check_input_file(p, ModelError)  # a FIFO or a device would block np.load; a huge file is refused
    try:
        with open(p, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # closed when np.load fails too
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ModelError(f"{p}: model file not found") from None
    except _UNREADABLE as exc:
        raise ModelError(f"{p}: not a readable .npz model file ({type(exc).__name__}: {exc})") from None
    missing = [k for k in _REQUIRED if k not in arrays]
    if missing:
        raise ModelError(f"{p}: not an igl-face model file: missing {', '.join(missing)}")
    if arrays["format"].shape != () or str(arrays["format"]) != FORMAT:
        raise ModelError(f"{p}: format is {arrays['format']!r}, expected {FORMAT!r}")
    v = arrays["format_version"]
    if v.shape != () or v.dtype.kind not in "iu" or int(v) not in SUPPORTED_VERSIONS:
        shown = int(v) if v.shape == () and v.dtype.kind in "iu" else repr(v.tolist())
        raise ModelError(f"{p}: format_version {shown} is not supported (this igl-face reads "
                         f"{', '.join(map(str, SUPPORTED_VERSIONS))}); upgrade igl-face")
    for k in _TEXT:
        if arrays[k].shape != () or arrays[k].dtype.kind != "U":
            raise ModelError(f"{p}: {k} must be a text scalar")
    names = arrays["expression_names"]
    if names.ndim != 1 or (names.size and names.dtype.kind != "U"):
        raise ModelError(f"{p}: expression_names must be a 1-D array of text")
    for k in _FLOAT:
        a = arrays[k]
        if a.dtype.kind not in "fiu":
            raise ModelError(f"{p}: {k} must be numeric, got dtype {a.dtype}")
        finite = np.isfinite(a) if k != "expression_bounds" else ~np.isnan(a)
        if not finite.all():
            raise ModelError(f"{p}: {k} contains NaN or infinite values")
    for k in (*_INT, "symmetry"):
        if k in arrays and arrays[k].dtype.kind not in "iu":
            raise ModelError(f"{p}: {k} must hold integers, got dtype {arrays[k].dtype}")
    std = arrays["identity_std"]
    if std.ndim == 1 and np.any(std <= 0):
        raise ModelError(f"{p}: identity_std must be positive")
    if arrays["mean"].ndim != 2 or arrays["mean"].shape[1] != 3:
        raise ModelError(f"{p}: mean must be (N,3), got {arrays['mean'].shape}")
    n3 = arrays["mean"].size
    eb = arrays["expression_basis"]
    if eb.ndim != 2 or eb.shape[0] != n3:
        raise ModelError(f"{p}: expression_basis must be ({n3},q), got {eb.shape}")
    if "symmetry" in arrays and arrays["symmetry"].shape != (n3 // 3,):
        raise ModelError(f"{p}: symmetry must be ({n3 // 3},), got {arrays['symmetry'].shape}")
    for k, cols in (("texcoords", 2), ("albedo", 3)):
        if k in arrays:
            a = arrays[k]
            if a.dtype.kind not in "fiu" or a.shape != (n3 // 3, cols) or not np.isfinite(a).all():
                raise ModelError(f"{p}: {k} must be ({n3 // 3},{cols}) finite numbers, "
                                 f"got {a.shape} {a.dtype}")
    try:
        return MorphableModel(
            mean=arrays["mean"], identity_basis=arrays["identity_basis"], identity_std=std,
            expression_basis=eb, expression_kind=str(arrays["expression_kind"]),
            expression_bounds=arrays["expression_bounds"],
            expression_names=tuple(str(s) for s in names), faces=arrays["faces"],
            landmark_vertices=arrays["landmark_vertices"], contour_right=arrays["contour_right"],
            contour_left=arrays["contour_left"], name=str(arrays["name"]), units=str(arrays["units"]),
            symmetry=arrays.get("symmetry"), licence=str(arrays["licence"]) if "licence" in arrays else "",
            texcoords=arrays.get("texcoords"), albedo=arrays.get("albedo"),
        )
    except ModelError as exc:
        raise ModelError(f"{p}: {exc}") from None


def model_arrays(model: MorphableModel) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` format (the table above) for ``model``."""
    out = {
        "format": np.array(FORMAT),
        "format_version": np.array(SUPPORTED_VERSIONS[-1], np.int64),
        "name": np.array(model.name),
        "units": np.array(model.units),
        "licence": np.array(model.licence),
        "mean": np.asarray(model.mean, np.float64),
        "identity_basis": np.asarray(model.identity_basis, np.float64),
        "identity_std": np.asarray(model.identity_std, np.float64),
        "expression_basis": np.asarray(model.expression_basis, np.float64),
        "expression_kind": np.array(model.expression_kind),
        "expression_bounds": np.asarray(model.expression_bounds, np.float64),
        "expression_names": np.array(list(model.expression_names), dtype=np.str_).reshape(-1),
        "faces": np.asarray(model.faces, np.int64),
        "landmark_vertices": np.asarray(model.landmark_vertices, np.int64),
        "contour_right": np.asarray(model.contour_right, np.int64),
        "contour_left": np.asarray(model.contour_left, np.int64),
    }
    if model.symmetry is not None:
        out["symmetry"] = np.asarray(model.symmetry, np.int64)
    if model.texcoords is not None:
        out["texcoords"] = np.asarray(model.texcoords, np.float64)
    if model.albedo is not None:
        out["albedo"] = np.asarray(model.albedo, np.float64)
    return out


def write_model_npz(model: MorphableModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` to ``path`` in the igl-face ``.npz`` model format, atomically."""
    from igl_face.files import atomic_path

    if not isinstance(model, MorphableModel):
        raise ModelError(f"save_model_npz: expected a MorphableModel, got {type(model).__name__}")
    target = Path(path).expanduser()
    if target.suffix.lower() != ".npz":
        raise ModelError(f"{os.fspath(path)}: a model file must end in .npz")
    with atomic_path(target) as tmp, open(tmp, "wb") as f:
        np.savez(f, **model_arrays(model))
    return target


class NpzModel(ModelLoader):
    """A morphable model stored in igl-face's documented .npz format.

    Parameters
    ----------
    path : the ``.npz`` file (written by ``NpzModel.save``).
    """

    name: ClassVar[str] = "npz"
    suffixes: ClassVar[tuple[str, ...]] = (".npz",)
    schema: ClassVar[dict[str, Param]] = {
        "path": Param(str, "the .npz file", optional=True),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset({"ibug68"})

    def __init__(self, *, path: str | None = None) -> None:
        self.path = path

    def source_files(self) -> list[Path]:
        """The file ``load`` reads (its size and time key the per-process model cache)."""
        return [] if self.path is None else [Path(self.path).expanduser()]

    @classmethod
    def save(cls, model: MorphableModel, path: str | os.PathLike[str]) -> Path:
        """Write ``model`` to ``path`` (``.npz``) in this format, atomically."""
        return write_model_npz(model, path)

    def load(self) -> MorphableModel:
        if self.path is None:
            raise ModelError("npz model loader: no path given (use load_model('model.npz'))")
        return read_model_npz(os.path.expanduser(self.path))
