"""Landmark detectors (plugin kind ``detector``): photo in, faces with landmarks out.

A detector plugin's ``detect(image)`` returns a list of ``Detection`` (largest face first; an
empty list when the photo shows no face, never an error). Each has a face box, a score and
landmarks in a named scheme: ``ibug68`` itself, or the detector's own scheme with a mapping to
``ibug68`` registered here (``SCHEMES``), so every detector feeds the fitter the same 68 points.

Pixel coordinates are the project's everywhere: x to the right, y down, the origin at the top-left
corner of the top-left pixel (its centre is at ``(0.5, 0.5)``).

The ``facemesh468`` scheme is MediaPipe FaceMesh's (Kartynnik et al. 2019). Its mapping to ibug-68
(``FACEMESH_TO_IBUG68``) is a table of barycentric blends of FaceMesh points, derived from geometry
by ``benchmarks/derive_facemesh_mapping.py``: the Surrey Face Model is fitted to a photo's ibug
annotations (``igl_face.fit``), and each ibug point's fitted model vertex, projected into the
photo, is written as the blend of the FaceMesh triangle that contains it; the blends of several
photos are averaged. The triangles are the same on every photo (the Delaunay triangulation of a
frontal, mirror-symmetric mean of the photos' FaceMesh points), so that a blend means the same
on a frontal and a turned face. The jaw (ibug 1-17)
is the face's silhouette in a photo, which no fixed FaceMesh point follows: its points are blends
of the two nearest points of FaceMesh's face oval instead, found the same way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from igl_face.errors import ImageError, LandmarkError
from igl_face.plugin import Plugin

DETECTOR_MODEL_FILES: dict[str, str] = {
    "face_detection_short_range.tflite": "3bc182eb9f33925d9e58b5c8d59308a760f4adea8f282370e428c51212c26633",
    "face_detection_full_range.tflite": "99bf9494d84f50acc6617d89873f71bf6635a841ea699c17cb3377f9507cfec3",
    "face_landmark.tflite": "2efcb4f4de43c7614b80a3cc3e8a37354b3b3b40f75cce20f6f38f0f25d65493",
}
"""The ``mediapipe`` detector's model files (``DATA/detector/``) and their SHA-256."""


def detector_model_dir() -> Path | None:
    """The folder holding every file of ``DETECTOR_MODEL_FILES``: ``IGL_FACE_DATA/detector``, then
    ``cache_dir()/detector`` (where ``igl-face fetch-model detector`` stores them); None if neither."""
    from igl_face.data import search_dirs

    for d in search_dirs():
        if all((d / "detector" / f).is_file() for f in DETECTOR_MODEL_FILES):
            return d / "detector"
    return None


# ---- detections -----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Detection:
    """One detected face.

    Attributes
    ----------
    box : (4,) float64 ``(x0, y0, x1, y1)`` pixels
    score : float in [0, 1], the detector's confidence that this is a face
    landmarks : (n,2) float64 pixels in the detector's ``scheme``
    scheme : the landmark scheme's name (a key of ``SCHEMES``)
    confidence : (n,) float64 in [0, 1], per-point reliability (1: as good as any)
    depth : (n,) float64 or None, relative depth in pixels (smaller: nearer the camera)
    keypoints : (k,2) float64 or None, the face detector's own coarse keypoints
    """

    box: np.ndarray
    score: float
    landmarks: np.ndarray
    scheme: str
    confidence: np.ndarray
    depth: np.ndarray | None = None
    keypoints: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def area(self) -> float:
        """The box's area in square pixels."""
        return float(max(self.box[2] - self.box[0], 0.0) * max(self.box[3] - self.box[1], 0.0))

    def ibug68(self) -> np.ndarray:
        """``(68,2) float64``: the landmarks in the ibug-68 scheme (through ``SCHEMES``)."""
        if "ibug68" not in self._cache:
            self._cache["ibug68"] = to_ibug68(self.landmarks, self.scheme)
        return self._cache["ibug68"].copy()

    def ibug68_confidence(self) -> np.ndarray:
        """``(68,) float64``: each ibug point's confidence: the blend of its points' confidences
        times the mapping's own reliability for that point (``SCHEMES``)."""
        return to_ibug68_confidence(self.confidence, self.scheme)

    def to_dict(self, native: bool = False) -> dict[str, Any]:
        """A JSON-ready description: box, score, ibug-68 points and confidences (and, with
        ``native``, the detector's own points)."""
        d: dict[str, Any] = {
            "box": [float(v) for v in self.box],
            "score": float(self.score),
            "scheme": "ibug68",
            "landmarks": self.ibug68().tolist(),
            "confidence": self.ibug68_confidence().tolist(),
        }
        if native and self.scheme != "ibug68":
            d["native"] = {"scheme": self.scheme, "landmarks": self.landmarks.tolist(),
                           "confidence": self.confidence.tolist()}
        return d


class Detector(Plugin, ABC):
    """Base class of landmark detectors (kind ``detector``).

    ``detect(image)`` takes a photo array (``(h,w)`` grey, ``(h,w,3)`` RGB or ``(h,w,4)`` RGBA,
    uint8 or uint16, as ``igl_face.image.read_image`` returns; floats in [0, 1] too) and returns a
    list of ``Detection``, largest first, empty when there is no face. A bad array raises
    ``ImageError``. Subclasses set ``scheme`` and may override ``unavailable`` to say what is
    missing (a runtime, model files) before any photo is given.
    """

    kind: ClassVar[str] = "detector"
    scheme: ClassVar[str] = "ibug68"

    @abstractmethod
    def detect(self, image: np.ndarray) -> list[Detection]:
        """Every face in ``image``, largest first."""

    @classmethod
    def unavailable(cls) -> str | None:
        """Why this detector cannot run here (a missing runtime or model files), or None."""
        return None


def image_for_detection(image: Any, name: str = "image") -> np.ndarray:
    """``(h,w,3) uint8`` contiguous RGB of a photo array, or ``ImageError`` saying what is wrong.

    Grey is repeated to three channels, alpha dropped, uint16 scaled by 1/257, floats (which must
    be finite and in [0, 1]) by 255.
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"{name}: expected an image array (h,w[,3|4]), got {type(image).__name__}")
    a = image
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise ImageError(f"{name}: expected (h,w) grey, (h,w,3) RGB or (h,w,4) RGBA, got shape {a.shape}")
    if a.shape[0] < 8 or a.shape[1] < 8:
        raise ImageError(f"{name}: a {a.shape[1]}x{a.shape[0]} image is too small to hold a face")
    if a.dtype == np.uint8:
        pass
    elif a.dtype == np.uint16:
        a = (a // 257).astype(np.uint8)
    elif a.dtype.kind == "f":
        if not np.isfinite(a).all():
            raise ImageError(f"{name}: the image holds NaN or infinite values")
        if a.min() < 0 or a.max() > 1:
            raise ImageError(f"{name}: a float image must hold values in [0, 1] "
                             f"(got [{a.min():.3g}, {a.max():.3g}])")
        a = np.round(a * 255.0).astype(np.uint8)
    elif a.dtype == np.bool_ or a.dtype.kind in "iu":
        raise ImageError(f"{name}: expected uint8 or uint16 pixels, got {a.dtype}")
    else:
        raise ImageError(f"{name}: not an image of numbers (dtype {a.dtype})")
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    return np.ascontiguousarray(a[:, :, :3])


# ---- schemes and the facemesh468 -> ibug68 mapping -------------------------------------------
FACEMESH_OVAL = (10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400,
                 377, 152, 148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109)
"""FaceMesh's face oval, a closed loop of point indices from the top of the forehead (10) over the
face's left side (image right), the chin (152) and back up its right side."""

# The table below is written by benchmarks/derive_facemesh_mapping.py (see the module docstring).
# Per ibug point (0-based order): ((FaceMesh index, weight), ...), weights summing to 1.
FACEMESH_TO_IBUG68: tuple[tuple[tuple[int, float], ...], ...] = (
    ((234, 1.0000),),  # ibug 1
    ((93, 0.7545), (132, 0.0297), (234, 0.2158),),  # ibug 2
    ((58, 0.4684), (132, 0.5316),),  # ibug 3
    ((58, 0.5481), (132, 0.0557), (136, 0.0502), (172, 0.3460),),  # ibug 4
    ((136, 0.3551), (172, 0.6449),),  # ibug 5
    ((136, 0.4524), (150, 0.5476),),  # ibug 6
    ((149, 0.5115), (150, 0.0505), (176, 0.4381),),  # ibug 7
    ((148, 0.6858), (152, 0.0782), (176, 0.2360),),  # ibug 8
    ((152, 0.8734), (377, 0.1266),),  # ibug 9
    ((377, 0.2792), (378, 0.4610), (400, 0.2598),),  # ibug 10
    ((365, 0.0444), (378, 0.0321), (379, 0.5950), (400, 0.3286),),  # ibug 11
    ((288, 0.1397), (365, 0.0694), (379, 0.2888), (397, 0.5020),),  # ibug 12
    ((288, 0.4343), (361, 0.0994), (365, 0.2696), (397, 0.1967),),  # ibug 13
    ((288, 0.4364), (323, 0.1118), (361, 0.3341), (397, 0.1177),),  # ibug 14
    ((288, 0.0374), (323, 0.4831), (361, 0.3751), (454, 0.1044),),  # ibug 15
    ((323, 0.2649), (454, 0.7351),),  # ibug 16
    ((454, 1.0000),),  # ibug 17
    ((46, 0.4213), (70, 0.0724), (113, 0.2490), (156, 0.0568), (225, 0.0827), (226, 0.1178),),  # ibug 18
    ((52, 0.1162), (53, 0.4578), (105, 0.0598), (224, 0.1630), (225, 0.2033),),  # ibug 19
    ((52, 0.5108), (65, 0.1787), (66, 0.1079), (223, 0.1577), (224, 0.0448),),  # ibug 20
    ((65, 0.7592), (66, 0.0285), (107, 0.1516), (221, 0.0606),),  # ibug 21
    ((8, 0.0904), (9, 0.0335), (55, 0.6177), (107, 0.2188), (221, 0.0395),),  # ibug 22
    ((8, 0.0682), (9, 0.1906), (285, 0.4874), (336, 0.1396), (441, 0.1143),),  # ibug 23
    ((282, 0.0288), (295, 0.5955), (296, 0.0234), (336, 0.3211), (441, 0.0312),),  # ibug 24
    ((282, 0.4885), (295, 0.3868), (296, 0.0917), (334, 0.0329),),  # ibug 25
    ((282, 0.0599), (283, 0.5026), (293, 0.1169), (334, 0.0540), (443, 0.2667),),  # ibug 26
    ((259, 0.0873), (260, 0.2211), (276, 0.5358), (300, 0.0808), (383, 0.0441), (388, 0.0309),),  # ibug 27
    ((6, 0.0790), (168, 0.7112), (193, 0.0976), (417, 0.1121),),  # ibug 28
    ((195, 0.2348), (196, 0.0952), (197, 0.5171), (351, 0.0690), (419, 0.0839),),  # ibug 29
    ((4, 0.1536), (5, 0.6848), (248, 0.1363), (281, 0.0253),),  # ibug 30
    ((1, 0.1677), (4, 0.5445), (274, 0.1577), (275, 0.0791), (281, 0.0510),),  # ibug 31
    # ibug 32
    ((20, 0.0625), (97, 0.2393), (98, 0.0508), (165, 0.0459), (167, 0.4090), (240, 0.1609),
        (242, 0.0315),),
    ((37, 0.0793), (97, 0.2578), (141, 0.0734), (164, 0.2898), (167, 0.2997),),  # ibug 33
    ((0, 0.1011), (164, 0.7162), (326, 0.0814), (370, 0.1013),),  # ibug 34
    ((164, 0.1104), (267, 0.0738), (326, 0.4300), (393, 0.3858),),  # ibug 35
    ((327, 0.1248), (328, 0.0873), (391, 0.0675), (393, 0.4483), (460, 0.2722),),  # ibug 36
    # ibug 37
    ((7, 0.2593), (24, 0.1649), (25, 0.0605), (31, 0.0466), (110, 0.1390), (161, 0.0221), (163,
        0.0815), (226, 0.2262),),
    ((144, 0.1557), (145, 0.2721), (158, 0.0397), (159, 0.3304), (160, 0.2020),),  # ibug 38
    ((153, 0.1485), (157, 0.5934), (158, 0.2581),),  # ibug 39
    # ibug 40
    ((26, 0.0632), (112, 0.4363), (128, 0.0353), (155, 0.0537), (232, 0.1683), (233, 0.1714),
        (243, 0.0719),),
    ((22, 0.3676), (23, 0.2808), (153, 0.0894), (231, 0.2231), (232, 0.0391),),  # ibug 41
    ((23, 0.4185), (24, 0.1477), (144, 0.2040), (145, 0.1443), (231, 0.0855),),  # ibug 42
    ((256, 0.2946), (381, 0.2219), (382, 0.1605), (399, 0.1962), (419, 0.1267),),  # ibug 43
    ((374, 0.0435), (380, 0.0618), (384, 0.3769), (385, 0.4219), (398, 0.0217), (414, 0.0743),),  # ibug 44
    ((373, 0.1873), (374, 0.0642), (385, 0.1023), (386, 0.3819), (387, 0.2643),),  # ibug 45
    ((255, 0.1296), (263, 0.4029), (359, 0.1074), (373, 0.2469), (390, 0.0827), (467, 0.0305),),  # ibug 46
    ((252, 0.0401), (253, 0.3281), (254, 0.0622), (373, 0.5213), (380, 0.0483),),  # ibug 47
    ((252, 0.1373), (253, 0.3749), (374, 0.1016), (380, 0.1902), (451, 0.1375), (452, 0.0585),),  # ibug 48
    # ibug 49
    ((43, 0.2189), (57, 0.0357), (61, 0.0787), (77, 0.0230), (91, 0.2176), (106, 0.0747), (146,
        0.3514),),
    ((39, 0.0977), (40, 0.1922), (41, 0.0432), (74, 0.2125), (80, 0.4297), (88, 0.0247),),  # ibug 50
    ((0, 0.2457), (11, 0.1085), (37, 0.2804), (72, 0.2310), (82, 0.0918), (164, 0.0427),),  # ibug 51
    ((0, 0.4566), (11, 0.2108), (12, 0.1633), (164, 0.0619), (267, 0.0727), (302, 0.0347),),  # ibug 52
    ((0, 0.0616), (11, 0.0433), (164, 0.0526), (267, 0.4390), (302, 0.3007), (312, 0.1029),),  # ibug 53
    # ibug 54
    ((269, 0.3028), (270, 0.1424), (272, 0.2848), (304, 0.1841), (324, 0.0250), (391, 0.0373),
        (415, 0.0235),),
    ((292, 0.1620), (307, 0.0264), (308, 0.1552), (321, 0.3159), (375, 0.3405),),  # ibug 55
    ((320, 0.1168), (321, 0.1836), (335, 0.0707), (404, 0.1415), (405, 0.3847), (406, 0.1027),),  # ibug 56
    ((313, 0.1819), (314, 0.6454), (315, 0.0627), (405, 0.0227), (406, 0.0873),),  # ibug 57
    ((17, 0.7557), (18, 0.1333), (313, 0.1110),),  # ibug 58
    ((17, 0.0924), (83, 0.2004), (84, 0.6859), (181, 0.0214),),  # ibug 59
    ((91, 0.2346), (106, 0.1218), (181, 0.5952), (182, 0.0484),),  # ibug 60
    ((77, 0.3130), (90, 0.4566), (91, 0.0246), (95, 0.1425), (146, 0.0633),),  # ibug 61
    ((41, 0.3046), (73, 0.0224), (81, 0.1829), (87, 0.1186), (178, 0.3715),),  # ibug 62
    ((11, 0.1302), (12, 0.1250), (13, 0.2913), (14, 0.2410), (312, 0.0781), (317, 0.1343),),  # ibug 63
    ((271, 0.0551), (302, 0.0730), (303, 0.2582), (311, 0.0888), (318, 0.0714), (402, 0.4535),),  # ibug 64
    # ibug 65
    ((292, 0.2602), (307, 0.0700), (319, 0.2346), (320, 0.0542), (325, 0.2772), (375, 0.0378),
        (404, 0.0660),),
    # ibug 66
    ((314, 0.0310), (315, 0.2037), (316, 0.1113), (402, 0.1855), (403, 0.1432), (404, 0.2266),
        (405, 0.0986),),
    ((14, 0.0438), (15, 0.4440), (16, 0.4042), (315, 0.0443), (317, 0.0636),),  # ibug 67
    ((85, 0.1575), (86, 0.1377), (179, 0.1775), (180, 0.3948), (181, 0.1325),),  # ibug 68
)

FACEMESH_IBUG68_RELIABILITY: tuple[float, ...] = (
    0.100, 0.193, 0.172, 0.100, 0.126, 0.105, 0.147, 0.152, 0.477, 0.100, 0.100, 0.100, 0.100,
    0.100, 0.100, 0.149, 0.100, 0.229, 0.354, 0.727, 0.954, 0.613, 0.368, 0.430, 0.467, 0.326,
    0.257, 1.000, 1.000, 1.000, 1.000, 0.846, 1.000, 1.000, 1.000, 1.000, 0.359, 1.000, 1.000,
    1.000, 1.000, 0.750, 0.232, 0.848, 1.000, 0.571, 0.816, 0.860, 1.000, 1.000, 1.000, 0.871,
    0.881, 0.735, 0.777, 0.991, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 0.759,
    0.937, 1.000, 1.000,
)
"""Per ibug point, the mapping's reliability in (0, 1]: ``(s / s_i)^2`` clipped to [0.1, 1], with
``s_i`` the RMS distance (over the derivation photos, in eye-corner distances) between the blend and
the fitted model point, ``s`` the median of the 51 inner points' (an inverse-variance weight)."""


def _blend_matrix(table: Sequence[Sequence[tuple[int, float]]], n: int) -> np.ndarray:
    W = np.zeros((len(table), n))
    for i, row in enumerate(table):
        for j, w in row:
            W[i, j] += w
    if len(table):
        W /= W.sum(axis=1, keepdims=True)  # the table's 4-digit weights, summing to 1 exactly
    W.setflags(write=False)
    return W


@dataclass(frozen=True)
class Scheme:
    """A landmark scheme: its number of points and its blend matrix to ibug-68.

    ``to_ibug68 (68,n) float64``: ibug point ``i`` is ``to_ibug68[i] @ points``; None for ibug-68
    itself. ``reliability (68,)``: the mapping's per-point reliability in (0, 1].
    """

    name: str
    n_points: int
    to_ibug68: np.ndarray | None
    reliability: np.ndarray


SCHEMES: dict[str, Scheme] = {
    "ibug68": Scheme("ibug68", 68, None, np.ones(68)),
    "facemesh468": Scheme("facemesh468", 468, _blend_matrix(FACEMESH_TO_IBUG68, 468),
                          np.asarray(FACEMESH_IBUG68_RELIABILITY, np.float64)),
}
"""Landmark schemes by name."""


def _scheme(name: str) -> Scheme:
    if name not in SCHEMES:
        raise LandmarkError(f"unknown landmark scheme {name!r}; known: {', '.join(SCHEMES)}")
    return SCHEMES[name]


def to_ibug68(points: np.ndarray, scheme: str) -> np.ndarray:
    """``(68,2) float64`` ibug-68 landmarks of ``points (n,2)`` in ``scheme``."""
    s = _scheme(scheme)
    P = np.asarray(points, np.float64)
    if P.shape != (s.n_points, 2):
        raise LandmarkError(f"{scheme}: expected ({s.n_points},2) points, got shape {P.shape}")
    return P.copy() if s.to_ibug68 is None else s.to_ibug68 @ P


def to_ibug68_confidence(confidence: np.ndarray, scheme: str) -> np.ndarray:
    """``(68,) float64``: ibug-68 confidences of per-point ``confidence (n,)`` in ``scheme``."""
    s = _scheme(scheme)
    c = np.asarray(confidence, np.float64).reshape(-1)
    if c.shape != (s.n_points,):
        raise LandmarkError(f"{scheme}: expected {s.n_points} confidences, got {c.size}")
    return c.copy() if s.to_ibug68 is None else np.clip((s.to_ibug68 @ c) * s.reliability, 0.0, 1.0)


# ---- using a detector ------------------------------------------------------------------------
def create_detector(detector: str | Detector = "mediapipe", **params: Any) -> Detector:
    """A detector plugin instance from a name (``igl-face plugins detector``) or an instance."""
    from igl_face.errors import PluginError

    if isinstance(detector, Detector):
        return detector.set_params(**params) if params else detector
    if not isinstance(detector, str):
        raise PluginError(f"detector must be a plugin name or a Detector, got {type(detector).__name__}")
    return _cached_detector(detector, tuple(sorted(params.items())))


_DETECTORS: dict[tuple, Detector] = {}


def _cached_detector(name: str, params: tuple) -> Detector:
    from igl_face.registry import registry

    key = (name, params)
    if key not in _DETECTORS:
        _DETECTORS[key] = registry.create("detector", name, **dict(params))  # type: ignore[assignment]
    return _DETECTORS[key]


def detect_faces(image: np.ndarray, detector: str | Detector = "mediapipe") -> list[Detection]:
    """Every face in ``image`` (a photo array), largest first; empty when there is none."""
    return create_detector(detector).detect(image)


def detect_landmarks(
    image: np.ndarray,
    *,
    detector: str | Detector = "mediapipe",
    face: int | None = None,
    name: str = "image",
) -> tuple[np.ndarray, np.ndarray, Detection]:
    """The ibug-68 landmarks of one face: the largest, or the ``face``-th largest (0-based).

    Returns ``landmarks (68,2) float64``, ``confidence (68,) float64`` and the ``Detection``.
    Raises ``LandmarkError`` when the photo shows no face or fewer than ``face + 1``.
    """
    found = detect_faces(image, detector)
    k = 0 if face is None else int(face)
    if not found:
        raise LandmarkError(f"{name}: no face found (give its landmarks instead)")
    if k < 0 or k >= len(found):
        raise LandmarkError(f"{name}: face {k} asked for, but {len(found)} face(s) found "
                            f"(0 to {len(found) - 1}, largest first)")
    d = found[k]
    return d.ibug68(), d.ibug68_confidence(), d


__all__ = [
    "DETECTOR_MODEL_FILES",
    "FACEMESH_OVAL",
    "FACEMESH_TO_IBUG68",
    "SCHEMES",
    "Detection",
    "Detector",
    "Scheme",
    "create_detector",
    "detect_faces",
    "detect_landmarks",
    "detector_model_dir",
    "image_for_detection",
    "to_ibug68",
    "to_ibug68_confidence",
]
