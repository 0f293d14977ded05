"""The Surrey Face Model (SFM), read directly from the files eos ships in its ``share/`` folder.

P. Huber, G. Hu, R. Tena, P. Mortazavian, W. Koppen, W. Christmas, M. Rätsch, J. Kittler,
"A Multiresolution 3D Morphable Face Model and Fitting Framework", VISAPP 2016.

The ``.bin`` files are cereal binary archives (``cereal::BinaryOutputArchive``: native
little-endian, no header) written by eos. Their layout, as parsed here with numpy:

- ``MorphableModel``: ``uint32`` class version (1-4), then the shape ``PcaModel``, the colour
  ``PcaModel``; from version 2 an optional expression model (``uint8`` "empty" flag, then an
  ``int32`` variant index, 0 = ``PcaModel``, 1 = blendshapes); from version 3 optional landmark
  definitions (flag, ``uint64`` count, then (string, ``int32``) pairs); the texture coordinates
  (``uint64`` count, then count x 2 ``float64``); from version 4 the texture triangles.
- ``PcaModel``: mean, orthonormal basis, eigenvalues (each an Eigen ``float32`` matrix: ``int32``
  rows, ``int32`` cols, then the values column-major), then triangles (``uint64`` count, then
  count x 3 ``int32``).
- blendshapes file: ``uint64`` count, then each blendshape as a string (``uint64`` length and the
  bytes) and an Eigen ``float32`` deformation vector of length 3N.

Every read checks the bytes left, so a truncated or corrupted file gives a ``ModelError`` naming
the file, the byte offset and what was being read, never a crash or a huge allocation.

Conventions: eos's rescaled basis (orthonormal basis times ``sqrt(eigenvalue)``) becomes
``identity_basis`` and ``sqrt(eigenvalues)`` becomes ``identity_std``, so ``model.shape(a)`` equals
eos's ``draw_sample(a)``. The six blendshapes (anger, disgust, fear, happiness, sadness, surprise)
are the expression basis, weights in ``[0, inf)`` as in eos's non-negative expression fit.
``sfm_model_contours.json``'s ``right_contour`` lies at ``x < 0``, the same side as ibug 37 (the
face's right eye outer corner, vertex 177), so it is the face's right contour (ibug 1-8; image left
for a frontal photo). The shipped symmetry list covers only the 845 reference vertices, not the
3448 model vertices, so ``symmetry`` is left unset.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from igl_face.errors import ModelError
from igl_face.files import read_input
from igl_face.fitting.mapping import read_landmark_mapping as _read_mapping
from igl_face.fitting.mapping import read_model_contours as _read_contours
from igl_face.fitting.model import ModelLoader, MorphableModel
from igl_face.fitting.model_io import EOS_COMMIT
from igl_face.plugin import Param

SHAPE_FILE = "sfm_shape_3448.bin"
BLENDSHAPES_FILE = "expression_blendshapes_3448.bin"
MAPPING_FILE = "ibug_to_sfm.txt"
CONTOURS_FILE = "sfm_model_contours.json"
REQUIRED_FILES = (SHAPE_FILE, BLENDSHAPES_FILE, MAPPING_FILE, CONTOURS_FILE)

HOW_TO_GET = (
    "set IGL_FACE_DATA to a folder holding sfm/ (the Surrey Face Model files) or run "
    "`igl-face fetch-model sfm`"
)


class _Reader:
    """Bounds-checked little-endian reads over the bytes of one file."""

    def __init__(self, data: bytes, path: str) -> None:
        self.data = memoryview(data)
        self.path = path
        self.pos = 0

    def left(self) -> int:
        return len(self.data) - self.pos

    def fail(self, what: str, need: int | None = None) -> ModelError:
        extra = f" (needs {need} bytes, {self.left()} left)" if need is not None else ""
        return ModelError(f"{self.path}: truncated at byte {self.pos} while reading {what}{extra}")

    def take(self, n: int, what: str) -> memoryview:
        if n > self.left():
            raise self.fail(what, n)
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def scalar(self, fmt: str, what: str) -> int:
        return struct.unpack("<" + fmt, self.take(struct.calcsize(fmt), what))[0]

    def flag(self, what: str) -> bool:
        b = self.scalar("B", what)
        if b > 1:
            raise ModelError(f"{self.path}: byte {self.pos - 1}: {what} is {b}, not a boolean (corrupted?)")
        return bool(b)

    def array(self, dtype: str, count: int, what: str) -> np.ndarray:
        dt = np.dtype(dtype).newbyteorder("<")
        if count < 0 or count * dt.itemsize > self.left():
            raise self.fail(what, count * dt.itemsize)
        return np.frombuffer(self.take(count * dt.itemsize, what), dtype=dt).astype(dt.newbyteorder("="))

    def size(self, what: str, item_bytes: int) -> int:
        """A ``uint64`` element count, checked against the bytes left."""
        at = self.pos
        n = self.scalar("Q", f"the length of {what}")
        if n * item_bytes > self.left():
            self.pos = at
            raise ModelError(
                f"{self.path}: truncated at byte {at} while reading {what}: it claims {n} elements "
                f"({n * item_bytes} bytes), only {self.left() - 8} bytes left (or the file is corrupted)"
            )
        return n

    def string(self, what: str) -> str:
        n = self.size(what, 1)
        raw = bytes(self.take(n, what))
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ModelError(
                f"{self.path}: byte {self.pos - n}: {what} is not valid text (corrupted?)"
            ) from None

    def matrix(self, what: str) -> np.ndarray:
        """An Eigen ``float32`` matrix as a ``(rows, cols)`` float32 array."""
        at = self.pos
        rows = self.scalar("i", f"the row count of {what}")
        cols = self.scalar("i", f"the column count of {what}")
        if rows < 0 or cols < 0:
            raise ModelError(f"{self.path}: byte {at}: {what} has negative size {rows}x{cols} (corrupted?)")
        if rows * cols * 4 > self.left():
            raise ModelError(
                f"{self.path}: truncated at byte {at} while reading {what}: it claims {rows}x{cols} "
                f"values, only {self.left()} bytes left (or the file is corrupted)"
            )
        return self.array("f4", rows * cols, what).reshape(cols, rows).T

    def vector(self, what: str) -> np.ndarray:
        at = self.pos
        m = self.matrix(what)
        if m.size and m.shape[1] != 1:
            raise ModelError(f"{self.path}: byte {at}: {what} must be a column vector, got {m.shape}")
        return m.ravel()

    def triplets(self, what: str) -> np.ndarray:
        n = self.size(what, 12)
        return self.array("i4", 3 * n, what).reshape(n, 3)


def _read_pca_model(r: _Reader, what: str) -> dict[str, np.ndarray]:
    at = r.pos
    mean = r.vector(f"the {what} mean")
    basis = r.matrix(f"the {what} basis")
    eigenvalues = r.vector(f"the {what} eigenvalues")
    triangles = r.triplets(f"the {what} triangles")
    if mean.size and (mean.size % 3 or basis.shape[0] != mean.size or eigenvalues.size != basis.shape[1]):
        raise ModelError(
            f"{r.path}: {what} PCA model at byte {at} is inconsistent: mean {mean.size}, "
            f"basis {basis.shape}, {eigenvalues.size} eigenvalues (corrupted?)"
        )
    return {"mean": mean, "basis": basis, "eigenvalues": eigenvalues, "triangles": triangles}


def _read_blendshapes(r: _Reader) -> tuple[list[str], list[np.ndarray]]:
    n = r.size("the blendshape list", 16)
    names, vectors = [], []
    for i in range(n):
        names.append(r.string(f"the name of blendshape {i}"))
        vectors.append(r.vector(f"blendshape {i} ({names[-1]!r})"))
    return names, vectors


def _check_end(r: _Reader) -> None:
    if r.left():
        raise ModelError(f"{r.path}: {r.left()} unexpected bytes after the end of the data at byte {r.pos} "
                         "(corrupted, or not this kind of file?)")


def read_eos_model(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse an eos ``MorphableModel`` cereal binary file (format versions 1-4).

    Returns a dict with ``version``, ``shape`` and ``color`` (dicts of ``mean (3N,) float32``,
    ``basis (3N,p) float32`` orthonormal, ``eigenvalues (p,) float32``, ``triangles (M,3) int32``),
    ``expression`` (``None``, ``("pca", dict)`` or ``("blendshapes", (names, vectors))``),
    ``landmarks`` (``None`` or ``{name: vertex}``), ``texcoords (K,2) float64`` and
    ``texture_triangles (T,3) int32``.
    """
    r = _Reader(_read_bytes(path), os.fspath(path))
    version = r.scalar("I", "the format version")
    if not 1 <= version <= 4:
        raise ModelError(f"{r.path}: unknown eos model format version {version} (expected 1 to 4): "
                         "not an eos MorphableModel file, or corrupted")
    out: dict[str, Any] = {"version": version, "expression": None, "landmarks": None}
    out["shape"] = _read_pca_model(r, "shape")
    out["color"] = _read_pca_model(r, "colour")
    if version >= 2 and not r.flag("the expression-model-absent flag"):
        at = r.pos
        kind = r.scalar("i", "the expression model type")
        if kind == 0:
            out["expression"] = ("pca", _read_pca_model(r, "expression"))
        elif kind == 1:
            out["expression"] = ("blendshapes", _read_blendshapes(r))
        else:
            raise ModelError(f"{r.path}: byte {at}: unknown expression model type {kind} (corrupted?)")
    if version >= 3 and not r.flag("the landmark-definitions-absent flag"):
        n = r.size("the landmark definitions", 12)
        out["landmarks"] = {r.string("a landmark name"): r.scalar("i", "a landmark vertex") for _ in range(n)}
    n = r.size("the texture coordinates", 16)
    out["texcoords"] = r.array("f8", 2 * n, "the texture coordinates").reshape(n, 2)
    no_triangles = np.zeros((0, 3), np.int32)
    out["texture_triangles"] = r.triplets("the texture triangles") if version >= 4 else no_triangles
    _check_end(r)
    if out["shape"]["mean"].size == 0:
        raise ModelError(f"{r.path}: the model has an empty shape model")
    return out


def read_eos_blendshapes(path: str | os.PathLike[str]) -> tuple[list[str], np.ndarray]:
    """Parse an eos blendshapes cereal binary file: names and ``(3N,q) float64`` deformations."""
    r = _Reader(_read_bytes(path), os.fspath(path))
    names, vectors = _read_blendshapes(r)
    _check_end(r)
    return names, _stack(vectors, r.path)


def _stack(vectors: list[np.ndarray], path: str) -> np.ndarray:
    if not vectors:
        return np.zeros((0, 0))
    if len({v.size for v in vectors}) != 1:
        raise ModelError(f"{path}: blendshapes of different lengths {sorted({v.size for v in vectors})}")
    return np.stack(vectors, axis=1).astype(np.float64)


def read_landmark_mapping(path: str | os.PathLike[str], n_vertices: int) -> np.ndarray:
    """The ibug-68 to model-vertex mapping of an eos TOML file (``igl_face.fitting.mapping``)."""
    return _read_mapping(path, n_vertices, hint=HOW_TO_GET)


def read_model_contours(path: str | os.PathLike[str], n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``(right, left)`` contour candidates of an eos contour file (``igl_face.fitting.mapping``)."""
    return _read_contours(path, n_vertices, hint=HOW_TO_GET)


def _read_bytes(path: str | os.PathLike[str]) -> bytes:
    if not Path(path).exists():
        raise ModelError(f"{os.fspath(path)}: file not found; {HOW_TO_GET}")
    return read_input(path, ModelError)


def find_sfm_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The folder holding the SFM files: ``path``, or ``sfm/`` under ``IGL_FACE_DATA`` or the cache."""
    if path is not None:
        d = Path(path).expanduser()
        if not d.is_dir():
            raise ModelError(f"sfm model folder {os.fspath(path)!r} does not exist; {HOW_TO_GET}")
        return d
    from igl_face import data

    for base in data.search_dirs():
        if (base / "sfm" / SHAPE_FILE).is_file():
            return base / "sfm"
    searched = ", ".join(os.fspath(d / "sfm") for d in data.search_dirs())
    raise ModelError(f"the Surrey Face Model is not installed (searched {searched}); {HOW_TO_GET}")


def load_sfm(path: str | os.PathLike[str] | None = None, *, expressions: bool = True) -> MorphableModel:
    """Load the Surrey Face Model from the eos files in folder ``path`` (default: found as data)."""
    d = find_sfm_dir(path)
    m = read_eos_model(d / SHAPE_FILE)
    shape = m["shape"]
    mean = shape["mean"].astype(np.float64)
    n = mean.size // 3
    ev = shape["eigenvalues"].astype(np.float64)
    if not (np.isfinite(mean).all() and np.isfinite(shape["basis"]).all() and np.isfinite(ev).all()):
        raise ModelError(f"{d / SHAPE_FILE}: the shape model contains NaN or infinite values (corrupted?)")
    if np.any(ev <= 0):
        raise ModelError(f"{d / SHAPE_FILE}: the shape model has non-positive eigenvalues (corrupted?)")
    F = shape["triangles"].astype(np.int64)
    if F.size == 0 or F.min() < 0 or F.max() >= n:
        raise ModelError(f"{d / SHAPE_FILE}: triangles must index the model's {n} vertices (corrupted?)")
    std = np.sqrt(ev)
    basis = shape["basis"].astype(np.float64) * std

    kind, names, E = "blendshapes", (), np.zeros((3 * n, 0))
    src = d / SHAPE_FILE
    if m["expression"] is not None and m["expression"][0] == "pca":
        payload = m["expression"][1]
        if payload["mean"].size == 3 * n:  # eos adds the expression model's mean to every sample
            mean = mean + payload["mean"].astype(np.float64)
        if np.any(~(payload["eigenvalues"] > 0)):
            raise ModelError(f"{src}: the expression model has non-positive eigenvalues (corrupted?)")
    if expressions:
        if m["expression"] is not None:
            ekind, payload = m["expression"]
            if ekind == "pca":
                kind, E = "pca", payload["basis"].astype(np.float64) * np.sqrt(payload["eigenvalues"])
            else:
                names, E = tuple(payload[0]), _stack(payload[1], os.fspath(src))
        else:
            src = d / BLENDSHAPES_FILE
            names, E = read_eos_blendshapes(src)
            names = tuple(names)
        if E.size == 0:
            E = np.zeros((3 * n, 0))
        if E.shape[0] != 3 * n:
            raise ModelError(f"{src}: expressions have {E.shape[0] // 3} vertices, "
                             f"the shape model {n} (files of different models?)")
        if not np.isfinite(E).all():
            raise ModelError(f"{src}: expressions contain NaN or infinite values (corrupted?)")
    lm = read_landmark_mapping(d / MAPPING_FILE, n)
    right, left = read_model_contours(d / CONTOURS_FILE, n)
    # Files that parse but have the name and size of the pinned eos files with other bytes are
    # corrupted copies (a value overwritten in place would otherwise load silently).
    from igl_face.fitting.model_io import check_pinned_file

    for f in (SHAPE_FILE, MAPPING_FILE, CONTOURS_FILE, *([BLENDSHAPES_FILE] if src.name == BLENDSHAPES_FILE
                                                         else [])):
        check_pinned_file(d / f)
    uv = m["texcoords"]
    if uv.shape != (n, 2) or not np.isfinite(uv).all():
        uv = None  # a model without (usable) per-vertex texture coordinates: no texture layout
    return MorphableModel(
        mean=mean.reshape(n, 3), identity_basis=basis, identity_std=std, expression_basis=E,
        expression_kind=kind, expression_names=names, faces=F, landmark_vertices=lm,
        contour_right=right, contour_left=left, name="sfm", units="mm", licence=LICENCE, texcoords=uv,
    )


LICENCE = "Surrey Face Model: free for non-commercial use only (University of Surrey; see the eos repository)"
"""The terms the model's outputs carry."""


SFM_SOURCE: dict[str, Any] = {
    "base_url": f"https://raw.githubusercontent.com/patrikhuber/eos/{EOS_COMMIT}/share",
    "files": {
        "sfm_shape_3448.bin": "43750338ae533e7fb981e924b6f67ebde3d292f15ec4fc886ae5af14308ad980",
        "expression_blendshapes_3448.bin":
            "a77c81712fc5e8b08a1be4cd2824d51514e5bde6578109ae5240dfb3489efd43",
        "ibug_to_sfm.txt": "810810c457184526c7d54305ecbc5da764e2431b5e66025d921a7d424aebfac9",
        "sfm_model_contours.json": "c9e69bfa995ab19ac6b27abb07729eb0520a00bb192be12426ca6bce76f3fded",
        "sfm_3448_edge_topology.json":
            "5934e5ec34dd6779fda06d28a1f8d02ca9a238bff882e5ccd6da5af9fffe61d5",
        "sfm_reference.obj": "1ac929fc7db5a2ec5a1bc9160b92cf8478a360866422a35105717dbc5992ca56",
        "sfm_reference_annotated.obj":
            "f4b016f7f9442658c81855695ba591affab79066cbf0de937a3802ae27fdb9cf",
        "sfm_reference_symmetry.txt":
            "d26e02dbb2cf72bfa88bc6bf6f175bf261bae7aff00509cc0ff277675f2fff47",
    },
    "sizes": {
        "sfm_shape_3448.bin": 2784392, "expression_blendshapes_3448.bin": 248400,
        "ibug_to_sfm.txt": 3166, "sfm_model_contours.json": 679,
        "sfm_3448_edge_topology.json": 1861240, "sfm_reference.obj": 45107,
        "sfm_reference_annotated.obj": 47564, "sfm_reference_symmetry.txt": 3447,
    },
    "description": "the Surrey Face Model (low resolution, 3448 vertices) from the eos repository",
    "licence": "Surrey Face Model: free for non-commercial use only (see the eos repository).",
}
"""Where ``igl-face fetch-model sfm`` gets the files: eos's ``share/`` at the pinned commit, each
file checked against its SHA-256 (and size) before it is stored."""


class SurreyFaceModel(ModelLoader):
    """The Surrey Face Model (3448 vertices, 63 identity components, 6 expression blendshapes).

    Parameters
    ----------
    path : folder holding the eos SFM files; ``None`` finds ``sfm/`` under ``IGL_FACE_DATA``, then
        the cache (``igl-face fetch-model sfm`` fills it).
    expressions : include the expression blendshapes (otherwise ``q = 0``).
    """

    name: ClassVar[str] = "sfm"
    sources: ClassVar[dict[str, dict[str, Any]]] = {"sfm": SFM_SOURCE}
    schema: ClassVar[dict[str, Param]] = {
        "path": Param(str, "folder of the eos SFM files (none: IGL_FACE_DATA's sfm/, then the cache)",
                      optional=True),
        "expressions": Param(bool, "include the expression blendshapes"),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset({"blendshapes", "contours", "ibug68"})

    def __init__(self, *, path: str | None = None, expressions: bool = True) -> None:
        self.path = path
        self.expressions = expressions

    def source_files(self) -> list[Path]:
        """The files ``load`` reads (their size and time key the per-process model cache)."""
        try:
            d = find_sfm_dir(self.path)
        except ModelError:
            return []
        return [d / f for f in REQUIRED_FILES]

    def load(self) -> MorphableModel:
        return load_sfm(self.path, expressions=self.expressions)
