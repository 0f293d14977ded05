"""The columns of a batch's Parquet dataset (one row per input face).

=====================  ==========================================  =========================================
column                 Arrow type                                  meaning
=====================  ==========================================  =========================================
id                     string                                      the input's id (manifest) or relative path
landmarks_file         string (null)                               the landmark file (null: detected)
image_file             string (null)                               the photo (null: width/height given)
landmarks_detected     bool                                        the landmarks were detected in the photo
subject                string (null)                               the subject (manifest column or folder)
width, height          int32                                       image size in pixels (0 when unknown)
status                 string                                      ok, not-converged, invalid, failed,
                                                                   read-error, no-face
message                string                                      why, for every status but ok
model                  string                                      the model's name
model_source           string                                      the model as given: a loader name or a
                                                                   ``.npz`` path
stages                 string                                      JSON: each stage kind's plugin name and
                                                                   parameters, and the stopping rule
identity               fixed_size_list<float32>[p] (null)          identity coefficients (standard deviations)
expression             fixed_size_list<float32>[q] (null)          expression coefficients
camera_<plugin>        struct (null)                               the camera; see below
rms_residual_px        float32 (null)                              rms landmark residual, pixels
iterations             int16                                       fitter iterations
converged              bool                                        the stopping rule was met
seconds                float32                                     the chunk's time (reading, fitting,
                                                                   writing) per face
landmarks              fixed_size_list<float32>[136] (null)        input landmarks x0, y0, x1, ... (NaN:
                                                                   missing)
landmark_weights       fixed_size_list<float32>[68] (null)         detected: the detector's confidences,
                                                                   the fit's weights (null: given)
projected              fixed_size_list<float32>[136] (null)        the fitted model's landmark projections
mesh_file              string (null)                               with ``--meshes``: the face's PLY mesh
chunk                  int32                                       the chunk the row was fitted in
=====================  ==========================================  =========================================

Camera structs: ``camera_scaled_orthographic`` (and every camera stage without an affine matrix)
has ``quaternion`` (fixed_size_list<float64>[4], w x y z, w >= 0: the model-to-camera rotation
``R``), ``scale`` (float64, pixels per model unit), ``translation`` (fixed_size_list<float64>[2]
pixels) and ``yaw``, ``pitch``, ``roll`` (float64 degrees); a point ``p`` projects to
``scale * diag(1,-1) @ (R @ p)[:2] + translation``. ``camera_affine`` adds ``matrix``
(fixed_size_list<float64>[6], the 2x3 matrix row by row; ``x = matrix @ p + translation``).
``camera_perspective`` adds the pinhole camera (``igl_face.fitting.perspective.PerspectiveCamera``):
``offset`` (fixed_size_list<float64>[3], ``(tx, ty, tz)`` model units), ``focal_px`` (float64),
``principal_point`` (fixed_size_list<float64>[2] pixels) and ``focal_estimated`` (bool: under
its prior, not given); ``q = R @ p``, ``D = tz - q_z``, ``x = cx + f (q_x + tx) / D``,
``y = cy - f (q_y + ty) / D``; ``scale`` and ``translation`` there are its scaled orthographic
view at the model origin (``f / tz``, the origin's image). ``camera_from_struct`` reads any of
them back into the camera model.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from igl_face.batch.inputs import Rows


def stages_json(res: Any, cfg: Any) -> str:
    """The stages' names and parameters (``res.stages``) and the stopping rule, as JSON."""
    from igl_face.fitting.result import _json_params

    d: dict[str, Any] = {k: (None if s is None else {"name": s.name, "params": _json_params(s)})
                         for k, s in res.stages.items()}
    d["max_iterations"] = cfg.max_iterations
    d["tolerance"] = cfg.tolerance
    d["group_by_subject"] = cfg.group_by_subject
    return json.dumps(d, sort_keys=True)


def _fsl(values: np.ndarray, size: int, valid: np.ndarray, dtype: Any) -> Any:
    import pyarrow as pa

    flat = pa.array(np.ascontiguousarray(values, dtype=dtype).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, size, mask=pa.array(~valid))


def camera_column_name(camera_plugin: str) -> str:
    """``camera_<plugin>``, the plugin name with ``-`` as ``_``."""
    return "camera_" + camera_plugin.replace("-", "_")


def _is_perspective(res: Any) -> bool:
    from igl_face.fitting.perspective import PerspectiveCamera

    stage = res.stages.get("camera")
    if stage is not None:
        return "perspective" in getattr(stage, "capabilities", ())
    return res.cameras is not None and any(isinstance(c, PerspectiveCamera) for c in res.cameras)


def _perspective_fields(res: Any, ok: np.ndarray) -> list[tuple[str, Any]]:
    """The pinhole camera's own fields (none for other cameras)."""
    import pyarrow as pa

    from igl_face.fitting.perspective import PerspectiveCamera

    if not _is_perspective(res):
        return []
    n = len(ok)
    offset, principal = np.zeros((n, 3)), np.zeros((n, 2))
    focal, estimated = np.full(n, np.nan), np.zeros(n, bool)
    have = ok.copy()
    for i in np.flatnonzero(ok):
        c = None if res.cameras is None else res.cameras[i]
        if not isinstance(c, PerspectiveCamera):
            have[i] = False
            continue
        offset[i], principal[i], focal[i] = c.offset, c.principal, c.focal
        estimated[i] = c.focal_prior is not None
    return [("offset", _fsl(offset, 3, have, np.float64)), ("focal_px", pa.array(focal, mask=~have)),
            ("principal_point", _fsl(principal, 2, have, np.float64)),
            ("focal_estimated", pa.array(estimated, mask=~have))]


def camera_from_struct(c: dict[str, Any]) -> Any:
    """The camera model of a row's ``camera_<plugin>`` struct (as ``to_pylist`` gives it): a
    ``PerspectiveCamera`` where it has ``focal_px``, else a ``Camera`` (affine with ``matrix``)."""
    from igl_face.fitting.batch_algebra import rotation_from_quaternion
    from igl_face.fitting.camera import Camera

    R = rotation_from_quaternion(np.array(c["quaternion"], np.float64)[None])[0]
    if c.get("focal_px") is not None:
        from igl_face.fitting.perspective import PerspectiveCamera

        return PerspectiveCamera(R, c["offset"], c["focal_px"], c["principal_point"])
    A = None if c.get("matrix") is None else np.array(c["matrix"], np.float64).reshape(2, 3)
    return Camera(c["scale"], R, c["translation"], affine=A)


def result_table(res: Any, rows: Rows, status: np.ndarray, message: np.ndarray, cfg: Any, seconds: float,
                 mesh_files: list[str | None] | None, chunk: int = -1, detections: Any = None) -> Any:
    """One chunk's rows as a ``pyarrow.Table``: ``res`` a ``BatchFitResult`` over the rows;
    ``detections`` (``igl_face.batch.detect.Detections``) says which rows' landmarks were detected."""
    import pyarrow as pa

    n = len(rows["id"])
    ok = np.array([s in ("ok", "not-converged") for s in status], bool)
    p, q = res.identity.shape[1], res.expression.shape[1]
    ypr = res.yaw_pitch_roll
    cam_fields = [
        ("quaternion", _fsl(np.nan_to_num(res.quaternion), 4, ok, np.float64)),
        ("scale", pa.array(res.scale, pa.float64())),
        ("translation", _fsl(np.nan_to_num(res.translation), 2, ok, np.float64)),
        ("yaw", pa.array(ypr[:, 0])), ("pitch", pa.array(ypr[:, 1])), ("roll", pa.array(ypr[:, 2])),
    ]
    cam_name = res.stages["camera"].name if res.stages.get("camera") is not None else cfg.camera
    if res.affine is not None:
        cam_fields.append(("matrix", _fsl(np.nan_to_num(res.affine).reshape(n, 6), 6, ok, np.float64)))
    cam_fields += _perspective_fields(res, ok)
    camera = pa.StructArray.from_arrays([v for _, v in cam_fields], names=[k for k, _ in cam_fields],
                                        mask=pa.array(~ok))
    stages = stages_json(res, cfg)
    rms = np.where(ok, res.rms_residual_px, np.nan).astype(np.float32)
    cols = {
        "id": pa.array([str(v) for v in rows["id"]], pa.string()),
        "landmarks_file": pa.array(rows["landmarks"], pa.string()),
        "image_file": pa.array(rows["image"], pa.string()),
        "landmarks_detected": pa.array(np.zeros(n, bool) if detections is None else detections.detected),
        "subject": pa.array([None if s is None else str(s) for s in rows["subject"]], pa.string()),
        "width": pa.array(res.image_sizes[:, 0].astype(np.int32)),
        "height": pa.array(res.image_sizes[:, 1].astype(np.int32)),
        "status": pa.array([str(s) for s in status], pa.string()),
        "message": pa.array([str(m) for m in message], pa.string()),
        "model": pa.array([res.model.name] * n, pa.string()),
        "model_source": pa.array([str(cfg.model)] * n, pa.string()),
        "stages": pa.array([stages] * n, pa.string()),
        "identity": _fsl(np.nan_to_num(res.identity), p, ok, np.float32),
        "expression": _fsl(np.nan_to_num(res.expression), q, ok, np.float32),
        camera_column_name(cam_name): camera,
        "rms_residual_px": pa.array(rms, mask=~ok),
        "iterations": pa.array(np.where(ok, res.iterations, 0).astype(np.int16)),
        "converged": pa.array(np.asarray(res.converged, bool) & ok),
        "seconds": pa.array(np.full(n, seconds, np.float32)),
        "landmarks": _fsl(res.landmarks.reshape(n, 136), 136, np.isfinite(res.landmarks).any(axis=(1, 2)),
                          np.float32),
        "landmark_weights": _fsl(np.full((n, 68), np.nan) if detections is None else detections.weights, 68,
                                 np.zeros(n, bool) if detections is None else detections.detected,
                                 np.float32),
        "projected": _fsl(res.projected.reshape(n, 136), 136, ok, np.float32),
        "mesh_file": pa.array(mesh_files if mesh_files is not None else [None] * n, pa.string()),
        "chunk": pa.array(np.full(n, chunk, np.int32)),
    }
    return pa.table(cols)
