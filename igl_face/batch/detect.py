"""Landmarks detected on the worker, for the inputs that have a photo but no landmark file.

``detect_rows`` decodes each such photo on the worker (photos are never shipped: the driver only
lists them) and runs the detector plugin on it; the plugin and its model are made once per worker
process (``igl_face.image.detection.create_detector`` keeps them). The largest face is taken. A
photo without a face becomes its row's status ``no-face`` ("no face detected"), an unreadable one
``read-error``: neither fails the chunk. The detected faces are then fitted one by one with the
detector's confidences as weights and the Huber loss (``PhotoLandmarks.fit_options``), exactly as
``igl-face fit`` fits a photo given without landmarks; their detection costs several times their
fit, so vectorising those fits would gain little.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from igl_face.batch.inputs import Rows, needs_detection
from igl_face.errors import IglFaceError, ImageError
from igl_face.fitting.photo_landmarks import PhotoLandmarks

NO_FACE = "no-face"
"""The status of a photo in which the detector found no face."""


@dataclass
class Detections:
    """Per row of a chunk: ``views`` its detected ``PhotoLandmarks`` (None: not detected) and
    ``no_face (n,) bool``: a photo in which the detector found no face."""

    views: list[PhotoLandmarks | None]
    no_face: np.ndarray

    @classmethod
    def none(cls, n: int) -> Detections:
        return cls([None] * n, np.zeros(n, bool))

    @property
    def detected(self) -> np.ndarray:
        """``(n,) bool``: the row's landmarks were detected."""
        return np.array([v is not None for v in self.views], bool)

    @property
    def weights(self) -> np.ndarray:
        """``(n,68) float64`` the detector's confidences (NaN where not detected)."""
        W = np.full((len(self.views), 68), np.nan)
        for i, v in enumerate(self.views):
            if v is not None:
                W[i] = v.weights
        return W


def detect_rows(rows: Rows, detector: str, L: np.ndarray, err: list[str | None]) -> Detections:
    """Detect the landmarks of the rows with a photo and no landmark file into ``L (n,68,2)``
    (in place), clearing their ``err`` entries or setting them to the photo's problem; the
    decoded photo's size goes into the row's ``width``/``height``. Raises only for the detector
    itself (unknown, its runtime or models missing or corrupt): a problem of the whole job."""
    n = len(rows["id"])
    found = Detections.none(n)
    todo = np.flatnonzero(needs_detection(rows))
    if todo.size == 0:
        return found
    from igl_face.image import read_image
    from igl_face.image.detection import create_detector

    det = create_detector(detector)
    for i in todo:
        path = rows["image"][i]
        try:
            img = read_image(path)
            faces = det.detect(img)  # an ImageError is this photo's; a ModelError, the job's
        except ImageError as exc:
            err[i] = str(exc)
            continue
        rows["width"][i], rows["height"][i] = int(img.shape[1]), int(img.shape[0])
        if not faces:
            found.no_face[i] = True
            err[i] = f"{path}: no face detected"
            continue
        found.views[i] = PhotoLandmarks.from_detection(faces[0], detector)
        L[i] = found.views[i].landmarks
        err[i] = None
    return found


def check_input(source: Any, detector: str, ship_landmarks: bool) -> None:
    """Before any work: refuse an unknown ``detector``; for a folder with photos to detect, refuse
    ``--ship-landmarks`` (the workers would read no photo) and a detector that cannot run here."""
    from igl_face.registry import registry

    registry.get("detector", detector)
    n = getattr(source, "detect", None)
    if not n:
        return
    if ship_landmarks:
        raise IglFaceError(f"{source.path}: {n} photo(s) have no landmark file, and with --ship-landmarks "
                           "the workers read no photo to detect them in; give landmark files, or run "
                           "without --ship-landmarks (the workers then read the photos: shared storage)")
    check_detector(detector)


def check_detector(name: str) -> None:
    """Refuse a detector that cannot run here (its runtime or models missing)."""
    from igl_face.registry import registry

    why = registry.get("detector", name).unavailable()
    if why:
        raise IglFaceError(f"--detector {name}: the input has photos without landmark files to detect, "
                           f"but {why}")


def check_chunk(rows: Rows, detector: str) -> None:
    """``check_detector`` when a chunk (of a manifest: not known before) has photos to detect."""
    if any(needs_detection(rows)):
        check_detector(detector)


def ship_refusal(rows: Rows, err: list[str | None]) -> None:
    """With ``--ship-landmarks`` the workers read no photo: a row that needs detection gets a
    ``read-error`` saying so (``err``, in place)."""
    for i, need in enumerate(needs_detection(rows)):
        if need:
            err[i] = (f"{rows['image'][i]}: no landmark file, and with --ship-landmarks the workers read no "
                      "photo to detect them in (give landmark files, or run without --ship-landmarks on "
                      "shared storage)")


def fit_detected(res: Any, model: Any, cfg: Any, S: np.ndarray, rows: Rows, found: Detections) -> Any:
    """``res`` (a ``BatchFitResult`` over the chunk) with each detected face fitted alone with its
    fit options (confidence weights, Huber loss), as ``igl-face fit`` does."""
    from igl_face.batch.job import _result_arrays, _store
    from igl_face.fitting.api import fit

    idx = [i for i, v in enumerate(found.views) if v is not None]
    if not idx:
        return res
    arrays = _result_arrays(res)
    for i in idx:
        v = found.views[i]
        arrays["landmarks"][i] = v.landmarks  # kept in the row even if its fit fails
        try:
            r = fit(v.landmarks, tuple(int(s) for s in S[i]), model=model, **v.fit_options(),
                    **cfg.fit_options())
        except IglFaceError as exc:
            arrays["status"][i], arrays["message"][i] = "failed", f"{rows['id'][i]}: {exc}"
            continue
        _store(arrays, i, r)
    return type(res)(**{**res.__dict__, **arrays})
