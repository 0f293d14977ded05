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
photo, is written as the blend of the FaceMesh triangle (of the Delaunay triangulation of the 468
detected points) that contains it; the blends of several photos are averaged. The jaw (ibug 1-17)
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
    ((93, 0.7941), (234, 0.2059),),  # ibug 2
    ((58, 0.4467), (132, 0.5533),),  # ibug 3
    ((58, 0.5097), (132, 0.0590), (172, 0.4313),),  # ibug 4
    ((136, 0.3204), (172, 0.6796),),  # ibug 5
    ((136, 0.4372), (150, 0.5628),),  # ibug 6
    ((149, 0.5572), (176, 0.4428),),  # ibug 7
    ((148, 0.7796), (152, 0.0892), (176, 0.1312),),  # ibug 8
    ((152, 0.7967), (377, 0.2033),),  # ibug 9
    ((377, 0.2275), (378, 0.4608), (400, 0.3117),),  # ibug 10
    ((378, 0.0549), (379, 0.6607), (400, 0.2843),),  # ibug 11
    ((288, 0.0313), (365, 0.0956), (379, 0.2595), (397, 0.6136),),  # ibug 12
    ((288, 0.5197), (365, 0.2458), (397, 0.2345),),  # ibug 13
    ((288, 0.4668), (361, 0.4269), (397, 0.1063),),  # ibug 14
    ((288, 0.0379), (323, 0.5566), (361, 0.4054),),  # ibug 15
    ((323, 0.2991), (454, 0.7009),),  # ibug 16
    ((454, 1.0000),),  # ibug 17
    # ibug 18
    ((46, 0.4104), (113, 0.2723), (124, 0.0414), (139, 0.0823), (156, 0.0442), (225, 0.1293),
        (226, 0.0201),),
    ((52, 0.1743), (53, 0.3141), (162, 0.2213), (224, 0.1489), (225, 0.1413),),  # ibug 19
    ((52, 0.5777), (65, 0.2908), (66, 0.0456), (223, 0.0859),),  # ibug 20
    ((65, 0.4918), (66, 0.1621), (107, 0.1927), (221, 0.0413), (222, 0.1121),),  # ibug 21
    ((8, 0.1741), (55, 0.5787), (107, 0.2472),),  # ibug 22
    ((8, 0.0508), (9, 0.1738), (285, 0.5918), (336, 0.0997), (417, 0.0224), (442, 0.0616),),  # ibug 23
    ((282, 0.0451), (295, 0.5608), (296, 0.0296), (336, 0.2839), (441, 0.0496), (443, 0.0310),),  # ibug 24
    ((282, 0.5226), (283, 0.0284), (295, 0.4226), (334, 0.0264),),  # ibug 25
    ((276, 0.0269), (283, 0.4853), (293, 0.1369), (300, 0.0344), (443, 0.3165),),  # ibug 26
    # ibug 27
    ((260, 0.2155), (276, 0.2856), (300, 0.2254), (353, 0.1041), (383, 0.0516), (387, 0.0959),
        (388, 0.0219),),
    ((6, 0.0520), (8, 0.0635), (168, 0.5995), (193, 0.0797), (351, 0.0358), (417, 0.1695),),  # ibug 28
    ((6, 0.0706), (195, 0.1025), (197, 0.5330), (419, 0.2939),),  # ibug 29
    ((5, 0.3856), (195, 0.1312), (248, 0.0344), (281, 0.4489),),  # ibug 30
    ((1, 0.0732), (4, 0.3223), (5, 0.0544), (274, 0.1008), (275, 0.4494),),  # ibug 31
    ((75, 0.1630), (97, 0.0821), (141, 0.2269), (167, 0.3909), (240, 0.1069), (242, 0.0302),),  # ibug 32
    ((2, 0.2098), (94, 0.0393), (97, 0.1567), (164, 0.2741), (167, 0.3201),),  # ibug 33
    ((164, 0.6523), (326, 0.1137), (393, 0.1680), (462, 0.0660),),  # ibug 34
    ((328, 0.3406), (393, 0.6594),),  # ibug 35
    ((305, 0.0403), (327, 0.3171), (391, 0.0857), (393, 0.3421), (460, 0.2148),),  # ibug 36
    # ibug 37
    ((7, 0.1626), (24, 0.0833), (25, 0.1130), (31, 0.0587), (110, 0.0465), (161, 0.0725), (163,
        0.3018), (226, 0.1616),),
    ((144, 0.1343), (145, 0.2470), (158, 0.0527), (159, 0.4343), (160, 0.1316),),  # ibug 38
    ((153, 0.0897), (157, 0.7014), (158, 0.2089),),  # ibug 39
    ((112, 0.5821), (155, 0.0341), (232, 0.0758), (233, 0.1514), (244, 0.0972), (245, 0.0594),),  # ibug 40
    ((22, 0.5138), (23, 0.1912), (26, 0.0796), (153, 0.0871), (231, 0.1282),),  # ibug 41
    ((22, 0.0298), (23, 0.3009), (24, 0.2153), (144, 0.0387), (145, 0.3201), (153, 0.0953),),  # ibug 42
    ((252, 0.0839), (256, 0.2143), (357, 0.2257), (381, 0.3684), (412, 0.0395), (419, 0.0682),),  # ibug 43
    # ibug 44
    ((374, 0.0899), (380, 0.0739), (384, 0.2168), (385, 0.4312), (386, 0.0373), (398, 0.1252),
        (414, 0.0257),),
    ((373, 0.1689), (374, 0.1314), (385, 0.1340), (386, 0.1319), (387, 0.3885), (390, 0.0454),),  # ibug 45
    ((254, 0.1188), (255, 0.1517), (359, 0.4815), (373, 0.2024), (446, 0.0454),),  # ibug 46
    ((252, 0.0619), (253, 0.2209), (254, 0.2362), (373, 0.3411), (390, 0.0879), (451, 0.0520),),  # ibug 47
    ((252, 0.0832), (253, 0.4307), (374, 0.2265), (451, 0.1784), (452, 0.0812),),  # ibug 48
    ((43, 0.1216), (77, 0.4385), (91, 0.2201), (146, 0.2198),),  # ibug 49
    ((39, 0.2307), (41, 0.0485), (73, 0.2206), (78, 0.1291), (80, 0.3711),),  # ibug 50
    ((0, 0.4313), (11, 0.1253), (37, 0.1687), (72, 0.2111), (164, 0.0636),),  # ibug 51
    ((0, 0.4220), (11, 0.1735), (164, 0.0639), (267, 0.1391), (302, 0.1809), (312, 0.0207),),  # ibug 52
    ((267, 0.4866), (269, 0.0328), (302, 0.4228), (393, 0.0578),),  # ibug 53
    ((269, 0.1362), (270, 0.3139), (304, 0.3617), (391, 0.0568), (407, 0.0790), (415, 0.0525),),  # ibug 54
    ((273, 0.0767), (291, 0.2062), (306, 0.1015), (321, 0.1927), (375, 0.3344), (409, 0.0885),),  # ibug 55
    ((320, 0.1846), (321, 0.2388), (335, 0.1666), (405, 0.4100),),  # ibug 56
    ((314, 0.7291), (405, 0.0961), (406, 0.1748),),  # ibug 57
    ((17, 0.6809), (18, 0.0507), (313, 0.0640), (314, 0.2044),),  # ibug 58
    ((17, 0.1455), (18, 0.0612), (84, 0.7132), (85, 0.0800),),  # ibug 59
    ((90, 0.0681), (91, 0.0374), (106, 0.0838), (180, 0.3518), (181, 0.4589),),  # ibug 60
    ((42, 0.0382), (88, 0.1045), (89, 0.2020), (90, 0.2066), (95, 0.2774), (96, 0.1713),),  # ibug 61
    # ibug 62
    ((38, 0.0560), (41, 0.0886), (72, 0.0551), (81, 0.3133), (82, 0.1280), (87, 0.0677), (178,
        0.2912),),
    # ibug 63
    ((11, 0.0480), (12, 0.0698), (13, 0.2424), (14, 0.1919), (302, 0.1329), (312, 0.1947), (317,
        0.1203),),
    # ibug 64
    ((269, 0.0417), (271, 0.0819), (303, 0.2871), (310, 0.2349), (318, 0.1209), (402, 0.0954),
        (403, 0.1380),),
    # ibug 65
    ((291, 0.0760), (306, 0.2378), (307, 0.2890), (319, 0.1571), (324, 0.0251), (325, 0.1558),
        (375, 0.0243), (407, 0.0349),),
    ((315, 0.1161), (319, 0.0284), (402, 0.1140), (403, 0.3319), (404, 0.4095),),  # ibug 66
    ((14, 0.0690), (15, 0.5847), (16, 0.0467), (315, 0.0905), (316, 0.2092),),  # ibug 67
    ((85, 0.2129), (86, 0.2534), (179, 0.4883), (180, 0.0455),),  # ibug 68
)

FACEMESH_IBUG68_RELIABILITY: tuple[float, ...] = (
    0.100, 0.138, 0.134, 0.100, 0.113, 0.100, 0.148, 0.123, 0.259, 0.100, 0.100, 0.100, 0.100,
    0.100, 0.100, 0.109, 0.100, 0.236, 0.148, 0.539, 0.425, 0.226, 0.182, 0.212, 0.218, 0.145,
    0.114, 0.700, 1.000, 1.000, 0.803, 0.493, 1.000, 1.000, 1.000, 1.000, 0.343, 1.000, 1.000,
    1.000, 1.000, 0.726, 0.198, 0.339, 0.380, 0.189, 0.272, 0.303, 1.000, 1.000, 1.000, 1.000,
    0.957, 0.713, 0.524, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 0.545,
    1.000, 1.000, 1.000,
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
