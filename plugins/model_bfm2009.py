"""The Basel Face Model 2009, read from the user's own copy of its MATLAB file (scipy.io.loadmat).

P. Paysan, R. Knothe, B. Amberg, S. Romdhani, T. Vetter, "A 3D Face Model for Pose and
Illumination Invariant Face Recognition", AVSS 2009. The model's licence does not allow
redistribution: download ``PublicMM1/01_MorphableModel.mat`` from the University of Basel and
give its path.

Layout read: ``shapeMU (3N,1)`` in micrometres, ``shapePC (3N,p)`` orthonormal, ``shapeEV (p,1)``
standard deviations (not variances), ``tl (M,3)`` 1-based triangles, and ``texMU (3N,1)`` RGB in
[0, 255] (the per-vertex albedo). There is no expression model (``q = 0``). The ibug-68 mapping
and contours are eos's (``share/ibug_to_bfm2009.txt``, ``share/bfm2009_model_contours.json``):
``igl-face fetch-model bfm`` fetches them, or they are found under ``IGL_FACE_DATA/bfm``.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.model import ModelLoader, MorphableModel
from igl_face.fitting.model_io import EOS_COMMIT
from igl_face.fitting.pca_model import find_mapping_file, find_model_file, pca_model
from igl_face.plugin import Param

MAPPING_FILE = "ibug_to_bfm2009.txt"
CONTOURS_FILE = "bfm2009_model_contours.json"
LICENCE = ("Basel Face Model: non-commercial research use only, under the University of Basel's "
           "licence agreement")
HOW_TO_GET = ("the Basel Face Model 2009 is not redistributable: download 01_MorphableModel.mat "
              "from https://faces.dmi.unibas.ch/bfm/ and pass its path")
_KEYS = ("shapeMU", "shapePC", "shapeEV", "tl")


def read_bfm2009(path: str | os.PathLike[str], *, mapping: str | os.PathLike[str] | None = None,
                 contours: str | os.PathLike[str] | None = None, colour: bool = True,
                 max_components: int | None = None) -> MorphableModel:
    """Load a BFM 2009 ``.mat`` file; ``ModelError`` naming the file and the problem if it is bad."""
    import scipy.io

    p = find_model_file(path, "bfm2009", HOW_TO_GET)
    src = os.fspath(p)
    want = [*_KEYS, *(["texMU"] if colour else [])]
    try:
        d = scipy.io.loadmat(src, variable_names=want)
    except NotImplementedError:
        raise ModelError(f"{src}: a MATLAB v7.3 (HDF5) file; save it as MATLAB v5/v7 (save -v7) or use "
                         "the file as distributed") from None
    except (ValueError, TypeError, OSError, EOFError, KeyError, IndexError, zlib.error,
            scipy.io.matlab.MatReadError) as exc:
        raise ModelError(f"{src}: not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    missing = [k for k in _KEYS if k not in d]
    if missing:
        raise ModelError(f"{src}: has no {', '.join(missing)} (not the Basel Face Model 2009 "
                         "01_MorphableModel.mat?)")
    tl = np.asarray(d["tl"])
    if tl.dtype.kind not in "iuf" or tl.size == 0:
        raise ModelError(f"{src}: tl must hold triangle indices")
    if tl.min() < 1:
        raise ModelError(f"{src}: tl must hold 1-based (MATLAB) triangle indices, found {tl.min()}")
    # the model file is checked first: a bad one is named whether or not the mappings are installed
    mapping_p = find_mapping_file(mapping, MAPPING_FILE, "BFM 2009 landmark mapping")
    contours_p = find_mapping_file(contours, CONTOURS_FILE, "BFM 2009 model contour")
    return pca_model(src=src, name="bfm2009", mean=d["shapeMU"], basis=d["shapePC"], spread=d["shapeEV"],
                     spread_is_variance=False, faces=tl - 1, mapping=mapping_p, contours=contours_p,
                     colour=d.get("texMU") if colour else None, colour_scale=255.0,
                     max_components=max_components, licence=LICENCE)


MAPPINGS_SOURCE: dict[str, Any] = {
    "base_url": f"https://raw.githubusercontent.com/patrikhuber/eos/{EOS_COMMIT}/share",
    "files": {
        "ibug_to_bfm2009.txt":
            "42c9e50ce9ff37308fdd52f401c4572697c3473a4386dbbd11a7eb9613f4ad7f",
        "bfm2009_model_contours.json":
            "fa9f773698b7952aa20d58ebaac700ea21a053eb0a7ad35ec9e9000757f852a9",
    },
    "licence": ("These are only eos's landmark mappings and contours for the Basel Face Models; the "
                    "models themselves are not redistributable: download them from the University of "
                    "Basel (https://faces.dmi.unibas.ch/bfm/) and give their path."),
}
"""eos's landmark mapping and contours for this model (``igl-face fetch-model bfm``; never the model)."""


class BaselFaceModel2009(ModelLoader):
    """The Basel Face Model 2009 (MATLAB; shape and colour models) from your own copy.

    Parameters
    ----------
    path : the ``01_MorphableModel.mat`` file (the model is not redistributable)
    mapping, contours : eos's ibug-68 mapping (TOML) and contour (JSON) files; ``None`` finds them
        under ``bfm/`` in ``IGL_FACE_DATA`` or the cache (``igl-face fetch-model bfm``)
    colour : read the colour model's mean as the per-vertex albedo
    max_components : keep only the first shape components
    """

    name: ClassVar[str] = "bfm2009"
    sources: ClassVar[dict[str, dict[str, Any]]] = {"bfm": MAPPINGS_SOURCE}
    schema: ClassVar[dict[str, Param]] = {
        "path": Param(str, "the model file (the model is not redistributable: your own copy)", optional=True),
        "mapping": Param(str, "eos's ibug-68 mapping file (none: bfm/ under IGL_FACE_DATA or the cache)",
                         optional=True),
        "contours": Param(str, "eos's contour file (none: bfm/ under IGL_FACE_DATA or the cache)",
                          optional=True),
        "colour": Param(bool, "read the colour model's mean as the per-vertex albedo"),
        "max_components": Param(int, "keep only the first components of each basis (none: all)", low=1,
                                optional=True),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset({"contours", "ibug68", "albedo"})

    def __init__(self, *, path: str | None = None, mapping: str | None = None, contours: str | None = None,
                 colour: bool = True, max_components: int | None = None) -> None:
        self.path = path
        self.mapping = mapping
        self.contours = contours
        self.colour = colour
        self.max_components = max_components

    def source_files(self) -> list[Path]:
        """The files ``load`` reads (their size and time key the per-process model cache)."""
        files = [Path(x).expanduser() for x in (self.path, self.mapping, self.contours) if x is not None]
        return files if self.path is not None else []

    def load(self) -> MorphableModel:
        return read_bfm2009(self.path, mapping=self.mapping, contours=self.contours, colour=self.colour,
                            max_components=self.max_components)
