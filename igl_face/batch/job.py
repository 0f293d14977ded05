"""One chunk of a batch: read its files, fit its faces, return its rows as an Arrow table.

``fit_chunk(task)`` is what a Dask worker runs. It reads the chunk's landmark files (unless the
driver shipped the arrays: ``--ship-landmarks``) and the image sizes from the image headers,
fits every face with ``fit_batch`` (or each subject's photos jointly with ``fit_multi``), writes
the meshes if asked, and returns one row per input in the schema of ``igl_face.batch.schema``. A
face that cannot be read or fitted becomes a row with its status and message; only a problem of
the whole job (the model cannot be loaded, a stage name is unknown) raises.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.batch.headers import image_size_from_header
from igl_face.batch.inputs import Rows
from igl_face.errors import IglFaceError


@dataclass(frozen=True)
class JobConfig:
    """What every chunk of one run shares: the model, the stages and their parameters."""

    model: str = "sfm"
    camera: str = "scaled-orthographic"
    contour: str = "model-contour"
    expression: str | None = None
    identity: str = "linear-prior"
    refine: str | None = "gauss-newton"
    max_iterations: int = 10
    tolerance: float = 1e-2
    noise: float | None = None
    group_by_subject: bool = False
    meshes: str | None = None
    detector: str = "mediapipe"

    def fit_options(self) -> dict[str, Any]:
        return {"camera": self.camera, "contour": self.contour, "expression": self.expression,
                "identity": self.identity, "refine": self.refine, "max_iterations": self.max_iterations,
                "tolerance": self.tolerance, "noise": self.noise}


@dataclass
class ChunkTask:
    """One chunk: its index, its rows and, with ``--ship-landmarks``, their landmarks (and
    read errors) read by the driver."""

    index: int
    rows: Rows
    config: JobConfig
    landmarks: np.ndarray | None = None
    errors: list[str | None] = field(default_factory=list)


_PTS_HEADER = (b"version", b"n_points", b"image_size", b"#")


def _plain_pts(path: str) -> np.ndarray | None:
    """A well-formed 68-point ibug ``.pts`` file parsed in a few calls (``load_landmarks``'s
    result), or None for anything else: the caller then reads it with ``load_landmarks``, which
    names the problem. Reading tens of thousands of files, the general parser's time per line
    would cost as much as the fits."""
    if not path.lower().endswith(".pts"):
        return None
    from igl_face.files import read_input

    try:  # the checked read: a FIFO or /dev/zero named NAME.pts must not block or read for ever
        data = read_input(path, document=True)
    except IglFaceError:
        return None
    head, sep, rest = data.partition(b"{")
    body, sep2, _tail = rest.partition(b"}")
    if not (sep and sep2) or b"#" in body:
        return None
    for line in head.splitlines():
        s = line.strip().lower()
        if s and not s.startswith(_PTS_HEADER):
            return None
        if s.startswith(b"n_points") and s.split(b":", 1)[-1].strip() != b"68":
            return None
    lines = body.split()
    if len(lines) != 136 or body.count(b"\n") < 68:
        return None
    try:
        pts = np.array([float(t) for t in lines]).reshape(68, 2)
    except ValueError:
        return None
    if np.isinf(pts).any() or any(len(x.split()) != 2 for x in body.strip().splitlines()):
        return None
    pts[np.isnan(pts).any(axis=1)] = np.nan
    return pts


def read_landmarks(paths: list[str | None]) -> tuple[np.ndarray, list[str | None]]:
    """``(n,68,2)`` landmarks of the files (NaN where unreadable) and each file's error or None."""
    from igl_face.fitting.landmarks import load_landmarks

    L = np.full((len(paths), 68, 2), np.nan)
    err: list[str | None] = [None] * len(paths)
    for i, p in enumerate(paths):
        if p is None:
            err[i] = "no landmark file given"
            continue
        fast = _plain_pts(p)
        if fast is not None:
            L[i] = fast
            continue
        try:
            L[i] = load_landmarks(p)
        except IglFaceError as exc:
            err[i] = str(exc)
    return L, err


def image_sizes(rows: Rows, err: list[str | None]) -> np.ndarray:
    """``(n,2)`` image sizes of the rows: ``width``/``height`` where given, else from the image
    header; a row without either gets its message in ``err`` (and size 0)."""
    n = len(rows["id"])
    S = np.zeros((n, 2), np.int64)
    for i in range(n):
        if err[i] is not None:
            continue
        w, h = rows["width"][i], rows["height"][i]
        if w is not None and h is not None:
            S[i] = w, h
            continue
        img = rows["image"][i]
        if img is None:
            err[i] = f"{rows['landmarks'][i]}: no image beside it (and no width, height) for the image size"
            continue
        try:
            S[i] = image_size_from_header(img)
        except IglFaceError as exc:
            err[i] = str(exc)
    return S


def fit_chunk(task: ChunkTask) -> Any:
    """The chunk's rows as a ``pyarrow.Table`` (``igl_face.batch.schema``), one per input row."""
    from igl_face.batch.schema import result_table
    from igl_face.fitting.model_io import load_model

    t0 = time.perf_counter()
    cfg = task.config
    model = load_model(cfg.model)
    rows = task.rows
    from igl_face.batch.detect import NO_FACE, Detections, detect_rows, fit_detected

    if task.landmarks is None:
        L, err = read_landmarks(rows["landmarks"])
        found = detect_rows(rows, cfg.detector, L, err)  # photos without landmark files
    else:
        L, err = task.landmarks, list(task.errors)
        found = Detections.none(len(rows["id"]))
    S = image_sizes(rows, err)
    read = np.array([e is None for e in err], bool)
    if cfg.group_by_subject:
        res = _fit_subjects(model, cfg, L, S, rows, read, found)
    else:
        from igl_face.fitting.batch_fit import fit_batch

        det = found.detected
        Lb = np.where(det[:, None, None], np.nan, L) if det.any() else L  # fitted alone, below
        res = fit_batch(Lb, S, model=model, names=[str(i) for i in rows["id"]], **cfg.fit_options())
        res = fit_detected(res, model, cfg, S, rows, found)
    status = np.where(read, res.status, "read-error").astype(object)
    status[found.no_face] = NO_FACE
    message = np.where(read, res.message, np.array([e or "" for e in err], object)).astype(object)
    mesh_files = _write_meshes(cfg, res, rows, status) if cfg.meshes else None
    seconds = (time.perf_counter() - t0) / max(len(rows["id"]), 1)
    return result_table(res, rows, status, message, cfg, seconds, mesh_files, chunk=task.index,
                        detections=found)


def _fit_subjects(model: Any, cfg: JobConfig, L: np.ndarray, S: np.ndarray, rows: Rows,
                  read: np.ndarray, found: Any) -> Any:
    """``fit_multi`` per subject (each one's valid photos together), as a ``BatchFitResult``;
    detected landmarks weighted by their confidences, with a robust loss (``joint_fit_options``)."""
    from igl_face.fitting.api import fit_multi, initial_state
    from igl_face.fitting.batch_fit import fit_batch
    from igl_face.fitting.photo_landmarks import PhotoLandmarks, joint_fit_options

    # validate every photo and keep the layout of fit_batch's arrays: fit_batch with one
    # iteration gives the statuses of invalid faces; the joint fits then replace the rest
    base = fit_batch(L, S, model=model, names=[str(i) for i in rows["id"]],
                     **{**cfg.fit_options(), "max_iterations": 1})
    arrays = _result_arrays(base)
    subjects: dict[str, list[int]] = {}
    for i, s in enumerate(rows["subject"]):
        subjects.setdefault(str(s), []).append(i)
    for idx in subjects.values():
        good = []
        for i in idx:
            if not read[i]:
                continue
            try:
                initial_state(L[i], tuple(S[i]), model, name=str(rows["id"][i]))
                good.append(i)
            except IglFaceError:
                pass  # its status is fit_batch's 'invalid'
        if not good:
            continue
        try:
            views = [found.views[i] or PhotoLandmarks(L[i]) for i in good]
            m = fit_multi([v.landmarks for v in views], [tuple(S[i]) for i in good], model=model,
                          **joint_fit_options(views), **cfg.fit_options())
        except IglFaceError as exc:
            for i in good:
                arrays["status"][i], arrays["message"][i] = "failed", str(exc)
            continue
        for i, v in zip(good, m.views, strict=True):
            _store(arrays, i, v)
    return type(base)(**{**base.__dict__, **arrays})


def _result_arrays(res: Any) -> dict[str, np.ndarray]:
    """Writable copies of a ``BatchFitResult``'s arrays, for ``_store`` (messages of any length)."""
    arrays = {k: np.array(v, copy=True) for k, v in res.__dict__.items() if isinstance(v, np.ndarray)}
    arrays["status"] = arrays["status"].astype(object)
    arrays["message"] = arrays["message"].astype(object)
    return arrays


def _store(arrays: dict[str, np.ndarray], i: int, r: Any) -> None:
    """Put ``FitResult`` ``r`` into row ``i`` of ``BatchFitResult`` arrays (its landmarks, and its
    camera model where it is not a ``Camera``: ``cameras``)."""
    from igl_face.fitting.camera import Camera

    cam = r.camera
    if "cameras" in arrays or not isinstance(cam, Camera):
        cams = arrays.setdefault("cameras", np.full(len(arrays["status"]), None, object))
        cams[i] = None if isinstance(cam, Camera) else cam
    arrays["landmarks"][i] = r.landmarks
    arrays["identity"][i], arrays["expression"][i] = r.identity, r.expression
    arrays["scale"][i] = cam.depth_scale
    arrays["rotation"][i] = getattr(cam, "rotation", np.full((3, 3), np.nan))
    arrays["translation"][i] = getattr(cam, "translation", np.full(2, np.nan))
    if "affine" in arrays and cam.affine is not None:
        arrays["affine"][i] = cam.affine
    arrays["correspondences"][i], arrays["projected"][i] = r.correspondences, r.projected
    arrays["residuals"][i], arrays["rms_residual_px"][i] = r.residuals, r.rms_residual_px
    arrays["iterations"][i], arrays["converged"][i] = r.iterations, r.converged
    arrays["status"][i] = "ok" if r.converged else "not-converged"
    arrays["message"][i] = "" if r.converged else f"not converged after {r.iterations} iterations"


def _write_meshes(cfg: JobConfig, res: Any, rows: Rows, status: np.ndarray) -> list[str | None]:
    """Each fitted face's mesh as ``DIR/<id>.ply`` (binary, atomic); the paths, None where no fit."""
    from igl_face.mesh.io import write

    root = Path(cfg.meshes)
    out: list[str | None] = []
    F = res.model.faces
    for i, fid in enumerate(rows["id"]):
        if status[i] not in ("ok", "not-converged"):
            out.append(None)
            continue
        rel = Path(str(fid))
        if rel.is_absolute() or ".." in rel.parts:
            rel = Path(str(fid).replace("/", "_").replace("\\", "_").lstrip("."))
        p = root / rel.with_name(rel.name + ".ply")
        p.parent.mkdir(parents=True, exist_ok=True)
        write(p, res.vertices(i), F, binary=True)
        out.append(os.fspath(p))
    return out
