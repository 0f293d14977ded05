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
    ((93, 0.5414), (234, 0.4586),),  # ibug 2
    ((58, 0.2274), (132, 0.7726),),  # ibug 3
    ((58, 0.7531), (132, 0.0505), (172, 0.1963),),  # ibug 4
    ((136, 0.1038), (172, 0.8962),),  # ibug 5
    ((136, 0.6359), (150, 0.3641),),  # ibug 6
    ((149, 0.7352), (176, 0.2648),),  # ibug 7
    ((148, 0.8245), (176, 0.1755),),  # ibug 8
    ((152, 0.9347), (377, 0.0653),),  # ibug 9
    ((377, 0.2639), (378, 0.2503), (400, 0.4858),),  # ibug 10
    ((378, 0.2279), (379, 0.4495), (400, 0.3226),),  # ibug 11
    ((365, 0.1530), (379, 0.2934), (397, 0.5536),),  # ibug 12
    ((288, 0.4667), (365, 0.2815), (397, 0.2518),),  # ibug 13
    ((288, 0.4741), (361, 0.3869), (397, 0.1390),),  # ibug 14
    ((288, 0.0663), (323, 0.5128), (361, 0.4209),),  # ibug 15
    ((323, 0.3544), (454, 0.6456),),  # ibug 16
    ((454, 1.0000),),  # ibug 17
    ((46, 0.4682), (53, 0.0353), (113, 0.1559), (139, 0.0343), (225, 0.3063),),  # ibug 18
    ((52, 0.1914), (53, 0.2753), (105, 0.0545), (162, 0.1960), (224, 0.2827),),  # ibug 19
    ((52, 0.4454), (65, 0.4051), (66, 0.1045), (223, 0.0450),),  # ibug 20
    ((65, 0.4499), (66, 0.0756), (107, 0.3315), (221, 0.0507), (222, 0.0923),),  # ibug 21
    ((8, 0.1877), (9, 0.1092), (55, 0.5852), (107, 0.1179),),  # ibug 22
    ((8, 0.0254), (9, 0.0652), (285, 0.7623), (336, 0.0460), (417, 0.0273), (442, 0.0739),),  # ibug 23
    ((282, 0.0398), (285, 0.1095), (295, 0.7256), (336, 0.0306), (441, 0.0508), (443, 0.0438),),  # ibug 24
    ((282, 0.5320), (283, 0.0332), (295, 0.1112), (442, 0.1021), (443, 0.2215),),  # ibug 25
    ((257, 0.0432), (259, 0.2868), (276, 0.0675), (283, 0.4533), (293, 0.1096), (300, 0.0396),),  # ibug 26
    # ibug 27
    ((276, 0.2430), (300, 0.2194), (353, 0.1464), (383, 0.0578), (388, 0.1041), (466, 0.1012),
        (467, 0.1280),),
    ((6, 0.0796), (168, 0.6501), (351, 0.0345), (417, 0.2359),),  # ibug 28
    ((6, 0.0707), (195, 0.2704), (197, 0.2289), (419, 0.4300),),  # ibug 29
    ((4, 0.0552), (5, 0.2660), (195, 0.0930), (248, 0.0399), (275, 0.1417), (281, 0.4041),),  # ibug 30
    # ibug 31
    ((1, 0.0395), (4, 0.3072), (5, 0.0446), (274, 0.2142), (275, 0.2215), (440, 0.0244), (457,
        0.1487),),
    ((75, 0.1341), (94, 0.0487), (97, 0.1254), (141, 0.1593), (167, 0.4474), (240, 0.0852),),  # ibug 32
    ((0, 0.0644), (2, 0.2394), (97, 0.1197), (164, 0.2337), (167, 0.3429),),  # ibug 33
    ((0, 0.1265), (164, 0.5476), (326, 0.1263), (393, 0.1651), (462, 0.0345),),  # ibug 34
    ((267, 0.1239), (326, 0.0308), (328, 0.2756), (393, 0.5697),),  # ibug 35
    ((267, 0.0295), (327, 0.1866), (391, 0.1532), (393, 0.3909), (460, 0.2398),),  # ibug 36
    # ibug 37
    ((7, 0.1209), (25, 0.1129), (31, 0.0258), (144, 0.1555), (160, 0.0329), (161, 0.2077), (163,
        0.1497), (226, 0.1947),),
    ((28, 0.0243), (144, 0.1169), (145, 0.1457), (158, 0.1966), (159, 0.3902), (160, 0.1263),),  # ibug 38
    ((56, 0.0859), (153, 0.0692), (157, 0.6459), (158, 0.1228), (190, 0.0763),),  # ibug 39
    ((112, 0.4574), (233, 0.2532), (243, 0.0726), (244, 0.1896), (245, 0.0273),),  # ibug 40
    ((22, 0.5609), (23, 0.1731), (26, 0.2005), (153, 0.0656),),  # ibug 41
    ((23, 0.1132), (24, 0.1792), (144, 0.0459), (145, 0.4402), (153, 0.2216),),  # ibug 42
    ((252, 0.1370), (256, 0.2031), (343, 0.1309), (357, 0.0633), (381, 0.3266), (399, 0.1391),),  # ibug 43
    # ibug 44
    ((374, 0.1124), (380, 0.0852), (381, 0.1750), (384, 0.0976), (385, 0.4304), (386, 0.0387),
        (398, 0.0608),),
    ((373, 0.1908), (374, 0.2595), (385, 0.0370), (386, 0.0525), (387, 0.4055), (390, 0.0548),),  # ibug 45
    ((254, 0.2303), (255, 0.2122), (359, 0.3534), (446, 0.1011), (449, 0.0730), (450, 0.0301),),  # ibug 46
    ((253, 0.0220), (254, 0.3224), (373, 0.2386), (390, 0.1057), (450, 0.1965), (451, 0.1149),),  # ibug 47
    ((253, 0.5058), (277, 0.0455), (349, 0.0918), (373, 0.0338), (374, 0.1240), (451, 0.1991),),  # ibug 48
    # ibug 49
    ((43, 0.1603), (61, 0.0436), (62, 0.2590), (77, 0.1171), (90, 0.1048), (91, 0.1159), (146,
        0.1992),),
    ((39, 0.1521), (42, 0.0934), (73, 0.3381), (74, 0.0705), (78, 0.1703), (80, 0.1755),),  # ibug 50
    ((0, 0.3727), (11, 0.0810), (12, 0.1208), (37, 0.1282), (72, 0.2423), (164, 0.0550),),  # ibug 51
    # ibug 52
    ((0, 0.3755), (11, 0.1413), (12, 0.0729), (164, 0.0519), (267, 0.1435), (268, 0.1191), (302,
        0.0470), (312, 0.0489),),
    ((267, 0.4475), (268, 0.1525), (271, 0.0533), (302, 0.2995), (393, 0.0472),),  # ibug 53
    # ibug 54
    ((269, 0.1353), (270, 0.2342), (272, 0.0530), (304, 0.1784), (310, 0.0293), (391, 0.0383),
        (415, 0.3316),),
    # ibug 55
    ((273, 0.0597), (291, 0.0428), (306, 0.2735), (321, 0.2080), (375, 0.2907), (404, 0.0600),
        (405, 0.0653),),
    ((314, 0.0915), (320, 0.1231), (321, 0.2529), (335, 0.0876), (405, 0.3642), (406, 0.0807),),  # ibug 56
    ((17, 0.0670), (313, 0.1412), (314, 0.6093), (405, 0.0855), (406, 0.0971),),  # ibug 57
    ((17, 0.6232), (18, 0.1494), (84, 0.0458), (313, 0.0289), (314, 0.1527),),  # ibug 58
    ((17, 0.1085), (18, 0.0248), (83, 0.0277), (84, 0.8067), (181, 0.0323),),  # ibug 59
    ((90, 0.1898), (91, 0.0228), (106, 0.1119), (180, 0.2809), (181, 0.3946),),  # ibug 60
    # ibug 61
    ((77, 0.0362), (89, 0.2990), (90, 0.1502), (95, 0.1882), (96, 0.1499), (183, 0.0835), (191,
        0.0929),),
    ((38, 0.0990), (41, 0.1271), (81, 0.4714), (87, 0.1113), (178, 0.1912),),  # ibug 62
    ((12, 0.1155), (13, 0.3315), (14, 0.1976), (302, 0.1178), (312, 0.1147), (317, 0.1230),),  # ibug 63
    ((271, 0.0296), (303, 0.3356), (311, 0.1284), (318, 0.1363), (402, 0.3701),),  # ibug 64
    # ibug 65
    ((291, 0.1223), (306, 0.1034), (307, 0.2019), (319, 0.1667), (325, 0.1262), (375, 0.1103),
        (403, 0.0794), (404, 0.0898),),
    ((315, 0.2976), (402, 0.0236), (403, 0.4507), (404, 0.1941), (405, 0.0340),),  # ibug 66
    ((15, 0.5933), (16, 0.1276), (85, 0.0425), (315, 0.0334), (316, 0.2033),),  # ibug 67
    ((85, 0.0376), (86, 0.3462), (179, 0.3606), (180, 0.2556),),  # ibug 68
)

FACEMESH_IBUG68_RELIABILITY: tuple[float, ...] = (
    0.100, 0.207, 0.347, 0.314, 0.414, 0.328, 0.467, 0.357, 0.437, 0.105, 0.100, 0.100, 0.100,
    0.100, 0.101, 0.229, 0.100, 0.942, 0.311, 1.000, 1.000, 0.871, 1.000, 1.000, 0.575, 0.269,
    0.193, 1.000, 1.000, 0.701, 0.549, 0.832, 1.000, 1.000, 1.000, 0.977, 0.517, 0.801, 1.000,
    1.000, 1.000, 0.939, 0.306, 0.763, 0.769, 0.295, 0.415, 0.450, 1.000, 1.000, 1.000, 1.000,
    0.837, 0.867, 0.541, 0.790, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 0.474,
    0.855, 1.000, 1.000,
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
