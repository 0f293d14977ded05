"""The landmarks of a photo, given or detected, and the fit options they call for.

Every command that fits a photo (``fit``, ``fit-multi``, ``edit``, ``swap-mouth``, ``fit-compare``,
and ``fit-batch``'s workers) takes its landmarks from here: read from a landmark file, or found by
a detector plugin (``igl_face.image.detection``) when there is none. Detected landmarks are not
equally reliable, so ``PhotoLandmarks.fit_options`` gives the fitter the detector's per-point
confidences as weights and the Huber loss (``igl_face.fitting.driver.robust_weights``); given
landmarks are fitted by plain least squares with equal weights. A ``loss`` asked for wins::

    pl = photo_landmarks(img, "a.jpg", None, detector="mediapipe")   # detected: no file
    r = igl_face.fit(pl.landmarks, image_size(img), **pl.fit_options())
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

DETECTED_LOSS = "huber"
"""The loss for detected landmarks (outliers: a detector's misses)."""
GIVEN_LOSS = "squared"


@dataclass(frozen=True, eq=False)
class PhotoLandmarks:
    """``landmarks (68,2) float64`` pixels of a photo; ``weights (68,) float64`` the detector's
    confidences (None: given, weight 1 each); ``detector`` its plugin name (None: given)."""

    landmarks: np.ndarray
    weights: np.ndarray | None = None
    detector: str | None = None

    @property
    def detected(self) -> bool:
        return self.detector is not None

    def loss(self, loss: str | None = None) -> str:
        """``loss`` if given, else Huber for detected landmarks and least squares for given ones."""
        return loss if loss is not None else (DETECTED_LOSS if self.detected else GIVEN_LOSS)

    def fit_options(self, loss: str | None = None) -> dict[str, Any]:
        """``weights`` and ``loss`` keyword arguments for ``igl_face.fit``."""
        return {"weights": self.weights, "loss": self.loss(loss)}

    @classmethod
    def from_detection(cls, detection: Any, detector: str) -> PhotoLandmarks:
        """The ibug-68 points and confidences of a ``Detection`` found by ``detector``."""
        return cls(detection.ibug68(), detection.ibug68_confidence(), detector)


def joint_fit_options(views: Sequence[PhotoLandmarks], loss: str | None = None) -> dict[str, Any]:
    """``weights_list`` and ``loss`` for ``igl_face.fit_multi`` over photos ``views``: the robust
    loss when any of them was detected (unless ``loss`` is given)."""
    default = DETECTED_LOSS if any(v.detected for v in views) else GIVEN_LOSS
    return {"weights_list": [v.weights for v in views], "loss": loss if loss is not None else default}


def detect_photo_landmarks(image: np.ndarray, detector: str = "mediapipe", face: int | None = None,
                           name: str = "image") -> PhotoLandmarks:
    """The landmarks of the largest face of ``image`` (or the ``face``-th largest, 0-based).

    Raises ``LandmarkError`` when the photo shows no face, or fewer than ``face + 1``.
    """
    from igl_face.image.detection import detect_landmarks

    _, _, det = detect_landmarks(image, detector=detector, face=face, name=name)
    return PhotoLandmarks.from_detection(det, detector)


def photo_landmarks(image: np.ndarray, image_path: str | os.PathLike[str], landmarks_path: str | None,
                    detector: str = "mediapipe", face: int | None = None) -> PhotoLandmarks:
    """The landmarks of photo ``image`` (read from ``image_path``): from ``landmarks_path``, checked
    against the image, or detected when it is None (``face`` only applies then)."""
    from igl_face.errors import IglFaceError
    from igl_face.fitting.landmarks import check_landmarks_in_image, load_landmarks
    from igl_face.image import image_size

    if landmarks_path is not None:
        if face is not None:
            raise IglFaceError(f"--face applies to detected landmarks, but {landmarks_path} is given")
        lm = load_landmarks(landmarks_path)
        check_landmarks_in_image(lm, image_size(image), name=os.fspath(landmarks_path))
        return PhotoLandmarks(lm)
    return detect_photo_landmarks(image, detector, face, os.fspath(image_path))
