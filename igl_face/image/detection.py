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
    ((93, 0.7155), (234, 0.2845),),  # ibug 2
    ((58, 0.3833), (132, 0.6167),),  # ibug 3
    ((58, 0.5702), (132, 0.0557), (172, 0.3741),),  # ibug 4
    ((136, 0.2860), (172, 0.7140),),  # ibug 5
    ((136, 0.5072), (150, 0.4928),),  # ibug 6
    ((149, 0.5461), (150, 0.0495), (176, 0.4044),),  # ibug 7
    ((148, 0.6963), (152, 0.0742), (176, 0.2295),),  # ibug 8
    ((152, 0.8579), (377, 0.1421),),  # ibug 9
    ((377, 0.2782), (378, 0.4668), (400, 0.2550),),  # ibug 10
    ((365, 0.0344), (378, 0.0319), (379, 0.6050), (400, 0.3287),),  # ibug 11
    ((288, 0.0922), (365, 0.0684), (379, 0.2898), (397, 0.5495),),  # ibug 12
    ((288, 0.4798), (361, 0.0539), (365, 0.2710), (397, 0.1953),),  # ibug 13
    ((288, 0.4355), (323, 0.0552), (361, 0.3907), (397, 0.1186),),  # ibug 14
    ((288, 0.0377), (323, 0.5504), (361, 0.3748), (454, 0.0371),),  # ibug 15
    ((323, 0.2647), (454, 0.7353),),  # ibug 16
    ((454, 1.0000),),  # ibug 17
    # ibug 18
    ((46, 0.2680), (70, 0.1678), (113, 0.3172), (130, 0.0251), (156, 0.1123), (225, 0.0823),
        (226, 0.0272),),
    ((52, 0.0834), (53, 0.4808), (105, 0.0728), (224, 0.2136), (225, 0.1494),),  # ibug 19
    ((52, 0.5376), (65, 0.1709), (66, 0.1096), (223, 0.1818),),  # ibug 20
    ((55, 0.0439), (65, 0.7570), (66, 0.0384), (107, 0.1328), (221, 0.0279),),  # ibug 21
    ((8, 0.0936), (9, 0.0303), (55, 0.7009), (107, 0.1752),),  # ibug 22
    ((8, 0.0738), (9, 0.1674), (285, 0.6610), (295, 0.0352), (336, 0.0364), (441, 0.0261),),  # ibug 23
    ((282, 0.0288), (285, 0.0978), (295, 0.6547), (336, 0.2186),),  # ibug 24
    ((282, 0.4936), (295, 0.3371), (296, 0.0514), (334, 0.0329), (442, 0.0642), (443, 0.0208),),  # ibug 25
    ((257, 0.0283), (259, 0.0635), (283, 0.5097), (293, 0.1141), (334, 0.0428), (443, 0.2415),),  # ibug 26
    ((260, 0.1989), (276, 0.5309), (300, 0.0751), (383, 0.0547), (387, 0.0476), (388, 0.0928),),  # ibug 27
    ((6, 0.0805), (168, 0.7231), (193, 0.0834), (417, 0.1130),),  # ibug 28
    ((195, 0.2030), (196, 0.0489), (197, 0.5877), (351, 0.0644), (419, 0.0959),),  # ibug 29
    ((4, 0.0818), (5, 0.6491), (248, 0.1273), (281, 0.1417),),  # ibug 30
    ((1, 0.0904), (4, 0.5313), (274, 0.1556), (275, 0.1820), (281, 0.0406),),  # ibug 31
    ((97, 0.2518), (167, 0.4144), (240, 0.2547), (242, 0.0790),),  # ibug 32
    ((97, 0.2623), (141, 0.0601), (164, 0.3534), (167, 0.3241),),  # ibug 33
    ((164, 0.7681), (267, 0.0616), (326, 0.0853), (370, 0.0851),),  # ibug 34
    ((164, 0.0696), (326, 0.4206), (393, 0.5098),),  # ibug 35
    ((327, 0.1772), (328, 0.0716), (391, 0.0578), (393, 0.4179), (460, 0.2755),),  # ibug 36
    # ibug 37
    ((7, 0.2593), (24, 0.1308), (25, 0.0274), (31, 0.0404), (110, 0.0469), (161, 0.0221), (163,
        0.2076), (226, 0.2655),),
    ((144, 0.1420), (145, 0.2424), (158, 0.0722), (159, 0.3174), (160, 0.2259),),  # ibug 38
    ((153, 0.1205), (157, 0.6004), (158, 0.2791),),  # ibug 39
    ((26, 0.0918), (112, 0.4565), (155, 0.0537), (232, 0.0895), (233, 0.2410), (243, 0.0675),),  # ibug 40
    ((22, 0.4208), (23, 0.2847), (153, 0.1107), (231, 0.1168), (232, 0.0670),),  # ibug 41
    ((22, 0.1123), (23, 0.3753), (24, 0.1392), (144, 0.2276), (145, 0.1456),),  # ibug 42
    ((256, 0.2927), (381, 0.2259), (382, 0.1481), (399, 0.1925), (412, 0.1100), (419, 0.0309),),  # ibug 43
    ((374, 0.0435), (380, 0.0645), (381, 0.0293), (384, 0.2776), (385, 0.4286), (398, 0.1565),),  # ibug 44
    ((373, 0.1883), (374, 0.1593), (385, 0.1190), (386, 0.2574), (387, 0.2760),),  # ibug 45
    ((254, 0.1891), (255, 0.1401), (263, 0.3685), (359, 0.1335), (373, 0.1381), (467, 0.0307),),  # ibug 46
    ((253, 0.2941), (254, 0.0805), (373, 0.5167), (451, 0.1088),),  # ibug 47
    ((253, 0.3855), (374, 0.1043), (380, 0.1832), (451, 0.2542), (452, 0.0727),),  # ibug 48
    # ibug 49
    ((43, 0.2255), (57, 0.0309), (61, 0.0770), (77, 0.2876), (90, 0.0526), (91, 0.1667), (146,
        0.1598),),
    ((39, 0.0950), (40, 0.1681), (41, 0.0834), (73, 0.0758), (74, 0.2392), (80, 0.3384),),  # ibug 50
    ((0, 0.2789), (11, 0.1479), (37, 0.2735), (72, 0.2628), (164, 0.0370),),  # ibug 51
    ((0, 0.4612), (11, 0.3246), (164, 0.0543), (267, 0.0780), (302, 0.0819),),  # ibug 52
    ((0, 0.0658), (11, 0.0246), (164, 0.0442), (267, 0.4431), (302, 0.3941), (312, 0.0282),),  # ibug 53
    ((269, 0.3044), (270, 0.1499), (272, 0.2194), (304, 0.2147), (391, 0.0282), (415, 0.0834),),  # ibug 54
    ((292, 0.2149), (307, 0.0887), (308, 0.0600), (320, 0.1812), (321, 0.1265), (375, 0.3287),),  # ibug 55
    ((320, 0.0714), (321, 0.2193), (335, 0.0706), (404, 0.1919), (405, 0.4466),),  # ibug 56
    ((313, 0.0421), (314, 0.8202), (315, 0.0379), (405, 0.0221), (406, 0.0776),),  # ibug 57
    ((16, 0.0398), (17, 0.8611), (313, 0.0990),),  # ibug 58
    ((16, 0.0446), (17, 0.0464), (83, 0.0734), (84, 0.7478), (85, 0.0565), (182, 0.0313),),  # ibug 59
    ((91, 0.2876), (106, 0.0754), (180, 0.1778), (181, 0.4592),),  # ibug 60
    # ibug 61
    ((42, 0.0450), (77, 0.2570), (88, 0.1268), (90, 0.1864), (91, 0.0395), (95, 0.3062), (146,
        0.0390),),
    ((38, 0.1155), (41, 0.3230), (81, 0.1173), (87, 0.0660), (178, 0.3782),),  # ibug 62
    ((11, 0.0937), (12, 0.1626), (13, 0.2920), (14, 0.1875), (312, 0.1303), (317, 0.1339),),  # ibug 63
    ((271, 0.1166), (302, 0.0718), (303, 0.2078), (311, 0.1310), (318, 0.0711), (402, 0.4017),),  # ibug 64
    # ibug 65
    ((292, 0.2216), (307, 0.0814), (318, 0.1640), (319, 0.0671), (320, 0.0215), (324, 0.1023),
        (325, 0.2772), (375, 0.0650),),
    ((315, 0.0803), (316, 0.2370), (402, 0.1397), (403, 0.1847), (404, 0.3583),),  # ibug 66
    ((15, 0.7930), (16, 0.0795), (315, 0.0448), (317, 0.0827),),  # ibug 67
    ((85, 0.0254), (86, 0.2845), (179, 0.2849), (180, 0.4052),),  # ibug 68
)

FACEMESH_IBUG68_RELIABILITY: tuple[float, ...] = (
    0.100, 0.163, 0.199, 0.100, 0.161, 0.131, 0.175, 0.138, 0.284, 0.100, 0.100, 0.100, 0.100,
    0.100, 0.100, 0.147, 0.100, 0.205, 0.338, 0.731, 0.914, 0.526, 0.352, 0.377, 0.324, 0.184,
    0.139, 1.000, 1.000, 1.000, 0.971, 1.000, 1.000, 1.000, 1.000, 1.000, 0.255, 0.721, 1.000,
    1.000, 0.835, 0.540, 0.186, 0.572, 0.679, 0.273, 0.393, 0.443, 0.789, 1.000, 1.000, 1.000,
    1.000, 0.636, 0.682, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 0.693,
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
