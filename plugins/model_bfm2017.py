"""The Basel Face Model 2017, read from the user's own copy of its HDF5 file (through h5py).

T. Gerig, A. Morel-Forster, C. Blumer, B. Egger, M. Lüthi, S. Schönborn, T. Vetter, "Morphable
Face Models - An Open Framework", FG 2018. The model's licence does not allow redistribution:
download ``model2017-1_bfm_nomouth.h5`` (or ``model2017-1_face12_nomouth.h5``) from the
University of Basel and give its path.

Layout read (the statismo/scalismo HDF5 model layout): ``shape/model/{mean (3N,), pcaBasis (3N,p)
orthonormal, pcaVariance (p,)}``, ``shape/representer/cells (3,M)`` triangles,
``expression/model/{mean, pcaBasis, pcaVariance}`` (the expression model: a PCA expression basis,
fitted by the ``pca`` expression stage; its mean is added to the shape mean, as eos does) and
``color/model/mean`` (per-vertex RGB in [0, 1]: the model's ``albedo``). The ibug-68 landmark
mapping and contour candidates are eos's (``share/ibug_to_bfm2017-1_bfm_nomouth.txt``,
``share/bfm2017-1_bfm_nomouth_model_contours.json``): ``igl-face fetch-model bfm`` fetches them
into the cache, or they are found under ``IGL_FACE_DATA/bfm``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

from igl_face.errors import ModelError
from igl_face.fitting.model import ModelLoader, MorphableModel
from igl_face.fitting.model_io import EOS_COMMIT
from igl_face.fitting.pca_model import find_mapping_file, find_model_file, pca_model
from igl_face.plugin import Param

MAPPING_FILE = "ibug_to_bfm2017-1_bfm_nomouth.txt"
CONTOURS_FILE = "bfm2017-1_bfm_nomouth_model_contours.json"
LICENCE = ("Basel Face Model: non-commercial research use only, under the University of Basel's "
           "licence agreement")
HOW_TO_GET = ("the Basel Face Model 2017 is not redistributable: download model2017-1_bfm_nomouth.h5 "
              "from https://faces.dmi.unibas.ch/bfm/bfm2017.html and pass its path")


def read_bfm2017(path: str | os.PathLike[str], *, mapping: str | os.PathLike[str] | None = None,
                 contours: str | os.PathLike[str] | None = None, expressions: bool = True,
                 colour: bool = True, max_components: int | None = None) -> MorphableModel:
    """Load a BFM 2017 HDF5 file; ``ModelError`` naming the file and the problem if it is bad."""
    import h5py

    p = find_model_file(path, "bfm2017", HOW_TO_GET)
    src = os.fspath(p)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise ModelError(f"{src}: not a readable HDF5 file ({exc}); expected the BFM 2017 .h5") from None
    with f:
        def get(key: str, required: bool = True):  # noqa: ANN202
            if key not in f:
                if not required:
                    return None
                raise ModelError(f"{src}: has no dataset '{key}' (not a Basel Face Model 2017 file?)")
            d = f[key]
            if not isinstance(d, h5py.Dataset):
                raise ModelError(f"{src}: '{key}' is not a dataset")
            try:
                return d[()]
            except (OSError, ValueError, TypeError) as exc:
                raise ModelError(f"{src}: cannot read '{key}': {exc}") from None

        mean, basis = get("shape/model/mean"), get("shape/model/pcaBasis")
        var = get("shape/model/pcaVariance")
        cells = get("shape/representer/cells")
        expr = None
        if expressions and "expression/model/mean" in f:
            expr = (get("expression/model/mean"), get("expression/model/pcaBasis"),
                    get("expression/model/pcaVariance"))
        col = get("color/model/mean", required=False) if colour else None
    # the model file is checked first: a bad one is named whether or not the mappings are installed
    mapping_p = find_mapping_file(mapping, MAPPING_FILE, "BFM 2017 landmark mapping")
    contours_p = find_mapping_file(contours, CONTOURS_FILE, "BFM 2017 model contour")
    return pca_model(src=src, name="bfm2017", mean=mean, basis=basis, spread=var, spread_is_variance=True,
                     faces=cells, mapping=mapping_p, contours=contours_p, expression=expr, colour=col,
                     colour_scale=1.0, max_components=max_components, licence=LICENCE)


MAPPINGS_SOURCE: dict[str, Any] = {
    "base_url": f"https://raw.githubusercontent.com/patrikhuber/eos/{EOS_COMMIT}/share",
    "files": {
        "ibug_to_bfm2017-1_bfm_nomouth.txt":
            "419d1eea9de6f57f566dfc90a748d446a2af8ebc434d1ceeed4c124aa9ea06c5",
        "bfm2017-1_bfm_nomouth_model_contours.json":
            "9aabff00066875d5d6e4dba711919e30a60b43bfbf98ccbecb2ea8c0de33c0ea",
    },
    "licence": ("These are only eos's landmark mappings and contours for the Basel Face Models; the "
                    "models themselves are not redistributable: download them from the University of "
                    "Basel (https://faces.dmi.unibas.ch/bfm/) and give their path."),
}
"""eos's landmark mapping and contours for this model (``igl-face fetch-model bfm``; never the model)."""


class BaselFaceModel2017(ModelLoader):
    """The Basel Face Model 2017 (HDF5; shape, PCA expression and colour models) from your own copy.

    Parameters
    ----------
    path : the ``model2017-1_bfm_nomouth.h5`` file (the model is not redistributable)
    mapping, contours : eos's ibug-68 mapping (TOML) and contour (JSON) files; ``None`` finds them
        under ``bfm/`` in ``IGL_FACE_DATA`` or the cache (``igl-face fetch-model bfm``)
    expressions : include the PCA expression model (otherwise ``q = 0``)
    colour : read the colour model's mean as the per-vertex albedo
    max_components : keep only the first components of the shape and expression bases
    """

    name: ClassVar[str] = "bfm2017"
    sources: ClassVar[dict[str, dict[str, Any]]] = {"bfm": MAPPINGS_SOURCE}
    schema: ClassVar[dict[str, Param]] = {
        "path": Param(str, "the model file (the model is not redistributable: your own copy)", optional=True),
        "mapping": Param(str, "eos's ibug-68 mapping file (none: bfm/ under IGL_FACE_DATA or the cache)",
                         optional=True),
        "contours": Param(str, "eos's contour file (none: bfm/ under IGL_FACE_DATA or the cache)",
                          optional=True),
        "expressions": Param(bool, "include the PCA expression model"),
        "colour": Param(bool, "read the colour model's mean as the per-vertex albedo"),
        "max_components": Param(int, "keep only the first components of each basis (none: all)", low=1,
                                optional=True),
    }
    capabilities: ClassVar[frozenset[str]] = frozenset({"pca", "contours", "ibug68", "albedo"})

    def __init__(self, *, path: str | None = None, mapping: str | None = None, contours: str | None = None,
                 expressions: bool = True, colour: bool = True, max_components: int | None = None) -> None:
        self.path = path
        self.mapping = mapping
        self.contours = contours
        self.expressions = expressions
        self.colour = colour
        self.max_components = max_components

    def source_files(self) -> list[Path]:
        """The files ``load`` reads (their size and time key the per-process model cache)."""
        files = [Path(x).expanduser() for x in (self.path, self.mapping, self.contours) if x is not None]
        return files if self.path is not None else []

    def load(self) -> MorphableModel:
        return read_bfm2017(self.path, mapping=self.mapping, contours=self.contours,
                            expressions=self.expressions, colour=self.colour,
                            max_components=self.max_components)
