"""Batch fitting at scale: files in, a Parquet table out, on Dask (one machine or many).

``igl-face fit-batch INPUT --out RESULTS`` fits every face of a folder of landmark files or of a
manifest, in chunks, each chunk one Dask task that runs the vectorised ``igl_face.fit_batch``:

- ``inputs``: the input (folder, CSV or Parquet manifest) read in chunks, never whole
- ``headers``: image sizes from PNG/JPEG/PPM/BMP headers, without decoding the photo
- ``job``: one chunk on a worker: read, fit (``fit_batch``, or ``fit_multi`` per subject), meshes
- ``detect``: on the worker, the landmarks of photos without landmark files (detector plugin)
- ``schema``: the result table's columns (one row per input)
- ``output``: the results folder: Parquet parts written atomically, the run manifest, resume
- ``engine``: the driver: a local cluster or ``--scheduler``, bounded tasks in flight, progress
- ``report``: ``igl-face batch-report``: counts, residual histogram, worst faces, overlays
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "run_batch": "igl_face.batch.engine",
    "JobConfig": "igl_face.batch.job",
    "read_results": "igl_face.batch.output",
    "batch_report": "igl_face.batch.report",
    "image_size_from_header": "igl_face.batch.headers",
    "InputSource": "igl_face.batch.inputs",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'igl_face.batch' has no attribute {name!r}")
