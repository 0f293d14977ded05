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
is the face's outline in a photo, which no fixed FaceMesh point follows: as the annotation
protocol spaces the jaw points evenly along the outline, ibug 1, 9 and 17 sit at fixed places
along FaceMesh's face oval (``FACEMESH_JAW_ENDS``: the fitted model's points' nearest places on
the oval, averaged over the photos) and the others evenly between them by arc length through the
photo's own points (``jaw_blends``), so that a turned face's far side takes the shorter steps.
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
        return to_ibug68_confidence(self.confidence, self.scheme, self.landmarks)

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

_J0, _J1 = FACEMESH_OVAL.index(389), FACEMESH_OVAL.index(162)
FACEMESH_JAW_LOOP: tuple[int, ...] = FACEMESH_OVAL[_J0 : _J1 + 1][::-1]
"""The face oval below the forehead, from the subject's right temple (162, image left) down over
the chin (152) and up to the left temple (389): the curve the ibug jaw points (1-17) lie on."""

# Written by benchmarks/derive_facemesh_mapping.py: where ibug 1, 9 and 17 lie along
# FACEMESH_JAW_LOOP (loop index plus the fraction of the way to the next point).
FACEMESH_JAW_ENDS: tuple[float, float, float] = (1.526, 12.128, 23.245)

# The table below is written by benchmarks/derive_facemesh_mapping.py (see the module docstring).
# Per ibug point (0-based order): ((FaceMesh index, weight), ...), weights summing to 1.
FACEMESH_TO_IBUG68: tuple[tuple[tuple[int, float], ...], ...] = (
    ((127, 0.4743), (234, 0.5257),),  # ibug 1
    ((93, 0.7579), (234, 0.2421),),  # ibug 2
    ((93, 0.1141), (132, 0.8859),),  # ibug 3
    ((58, 0.9052), (132, 0.0948),),  # ibug 4
    ((136, 0.0500), (172, 0.9500),),  # ibug 5
    ((136, 0.5746), (150, 0.4254),),  # ibug 6
    ((149, 0.9890), (176, 0.0110),),  # ibug 7
    ((148, 0.7057), (176, 0.2943),),  # ibug 8
    ((152, 0.8720), (377, 0.1280),),  # ibug 9
    ((377, 0.3141), (400, 0.6859),),  # ibug 10
    ((378, 0.5010), (379, 0.4990),),  # ibug 11
    ((365, 0.9502), (397, 0.0498),),  # ibug 12
    ((288, 0.4181), (397, 0.5819),),  # ibug 13
    ((288, 0.4475), (361, 0.5525),),  # ibug 14
    ((323, 0.6753), (361, 0.3247),),  # ibug 15
    ((323, 0.0787), (454, 0.9213),),  # ibug 16
    ((356, 0.7552), (389, 0.2448),),  # ibug 17
    ((46, 0.5181), (70, 0.0570), (113, 0.2657), (124, 0.0205), (225, 0.0839), (226, 0.0548),),  # ibug 18
    ((52, 0.1244), (53, 0.5169), (105, 0.0859), (224, 0.0861), (225, 0.1867),),  # ibug 19
    ((52, 0.5858), (65, 0.1362), (66, 0.1710), (223, 0.0604), (224, 0.0466),),  # ibug 20
    ((52, 0.0286), (65, 0.6443), (66, 0.1172), (107, 0.1873), (221, 0.0227),),  # ibug 21
    ((8, 0.0555), (9, 0.0792), (55, 0.5323), (107, 0.2812), (221, 0.0518),),  # ibug 22
    ((8, 0.0364), (9, 0.2356), (285, 0.3922), (336, 0.2132), (441, 0.1226),),  # ibug 23
    ((282, 0.0392), (295, 0.4984), (296, 0.1355), (336, 0.3269),),  # ibug 24
    ((282, 0.4526), (295, 0.2138), (296, 0.2567), (334, 0.0769),),  # ibug 25
    ((282, 0.1759), (283, 0.4187), (293, 0.1929), (334, 0.0622), (443, 0.1503),),  # ibug 26
    # ibug 27
    ((260, 0.1642), (276, 0.4548), (293, 0.0208), (300, 0.1610), (383, 0.0301), (444, 0.0896),
        (445, 0.0795),),
    ((6, 0.0323), (8, 0.0884), (168, 0.6419), (193, 0.1159), (417, 0.1215),),  # ibug 28
    ((195, 0.1009), (196, 0.1337), (197, 0.6051), (351, 0.1068), (419, 0.0535),),  # ibug 29
    ((4, 0.0681), (5, 0.6751), (51, 0.0773), (195, 0.0292), (248, 0.1504),),  # ibug 30
    ((1, 0.2287), (4, 0.6020), (44, 0.0287), (275, 0.0534), (281, 0.0872),),  # ibug 31
    ((19, 0.1388), (98, 0.1141), (125, 0.1957), (167, 0.3635), (240, 0.1879),),  # ibug 32
    ((97, 0.1473), (141, 0.2281), (164, 0.2246), (167, 0.4000),),  # ibug 33
    ((0, 0.0345), (37, 0.0278), (164, 0.6944), (326, 0.0869), (370, 0.1564),),  # ibug 34
    ((164, 0.1424), (326, 0.4426), (328, 0.0507), (393, 0.3643),),  # ibug 35
    ((327, 0.1355), (328, 0.1135), (393, 0.4181), (460, 0.3329),),  # ibug 36
    # ibug 37
    ((7, 0.2846), (24, 0.0971), (25, 0.0815), (110, 0.0785), (161, 0.0397), (163, 0.1725), (226,
        0.2462),),
    ((144, 0.1389), (145, 0.1815), (158, 0.0306), (159, 0.4469), (160, 0.2020),),  # ibug 38
    ((56, 0.0304), (153, 0.0586), (157, 0.5682), (158, 0.3428),),  # ibug 39
    ((26, 0.1629), (112, 0.3479), (155, 0.1011), (233, 0.2321), (243, 0.1559),),  # ibug 40
    ((22, 0.4306), (23, 0.2613), (153, 0.1845), (231, 0.0680), (232, 0.0556),),  # ibug 41
    ((22, 0.0439), (23, 0.3957), (24, 0.0588), (144, 0.2886), (145, 0.1450), (153, 0.0680),),  # ibug 42
    ((256, 0.1822), (381, 0.3372), (382, 0.1472), (399, 0.0827), (412, 0.1553), (419, 0.0954),),  # ibug 43
    ((286, 0.1027), (374, 0.0612), (384, 0.3515), (385, 0.4588), (414, 0.0257),),  # ibug 44
    ((258, 0.0207), (373, 0.1488), (386, 0.5149), (387, 0.3156),),  # ibug 45
    ((255, 0.0651), (263, 0.3755), (359, 0.1799), (387, 0.0937), (390, 0.2388), (467, 0.0470),),  # ibug 46
    ((253, 0.1135), (254, 0.0209), (373, 0.6046), (374, 0.2609),),  # ibug 47
    ((252, 0.2790), (253, 0.2908), (374, 0.2361), (380, 0.1941),),  # ibug 48
    ((43, 0.2031), (61, 0.1201), (77, 0.1899), (91, 0.1774), (146, 0.3095),),  # ibug 49
    ((39, 0.2219), (40, 0.1287), (74, 0.2410), (80, 0.4084),),  # ibug 50
    ((0, 0.2515), (11, 0.0434), (37, 0.2703), (72, 0.3687), (164, 0.0661),),  # ibug 51
    ((0, 0.4330), (11, 0.3229), (72, 0.0466), (164, 0.0826), (267, 0.0839), (302, 0.0309),),  # ibug 52
    ((0, 0.0556), (11, 0.1388), (164, 0.0628), (267, 0.4406), (302, 0.3022),),  # ibug 53
    ((269, 0.3229), (270, 0.0769), (304, 0.3683), (310, 0.1770), (391, 0.0549),),  # ibug 54
    # ibug 55
    ((292, 0.2172), (307, 0.2557), (320, 0.1379), (321, 0.0831), (375, 0.1900), (408, 0.0370),
        (409, 0.0791),),
    ((320, 0.1829), (321, 0.2008), (404, 0.1939), (405, 0.4224),),  # ibug 56
    ((17, 0.0354), (314, 0.7640), (315, 0.0991), (405, 0.0647), (406, 0.0367),),  # ibug 57
    ((16, 0.0279), (17, 0.8608), (314, 0.1113),),  # ibug 58
    ((17, 0.0389), (84, 0.9126), (85, 0.0485),),  # ibug 59
    ((91, 0.4150), (180, 0.0944), (181, 0.4906),),  # ibug 60
    ((77, 0.2790), (89, 0.1691), (90, 0.0430), (95, 0.4785), (96, 0.0304),),  # ibug 61
    ((38, 0.0818), (41, 0.1136), (73, 0.1214), (81, 0.3825), (178, 0.3007),),  # ibug 62
    ((11, 0.2283), (13, 0.4636), (14, 0.1328), (312, 0.1024), (317, 0.0729),),  # ibug 63
    ((267, 0.0550), (271, 0.1582), (303, 0.2720), (311, 0.2167), (402, 0.2980),),  # ibug 64
    ((292, 0.2771), (307, 0.0482), (318, 0.1059), (324, 0.3645), (325, 0.1414), (407, 0.0629),),  # ibug 65
    ((315, 0.0996), (316, 0.2276), (402, 0.2657), (403, 0.2604), (404, 0.1467),),  # ibug 66
    ((14, 0.1166), (15, 0.7054), (16, 0.0304), (85, 0.0321), (317, 0.1154),),  # ibug 67
    ((86, 0.2449), (179, 0.4211), (180, 0.3340),),  # ibug 68
)

FACEMESH_IBUG68_RELIABILITY: tuple[float, ...] = (
    0.100, 0.135, 0.100, 0.100, 0.132, 0.100, 0.113, 0.132, 0.468, 0.100, 0.100, 0.100, 0.100,
    0.100, 0.141, 0.224, 0.387, 0.204, 0.326, 0.518, 0.554, 0.358, 0.241, 0.292, 0.385, 0.356,
    0.325, 1.000, 0.960, 0.846, 0.913, 0.221, 0.720, 0.988, 1.000, 1.000, 0.345, 1.000, 1.000,
    1.000, 1.000, 0.796, 0.226, 0.763, 1.000, 0.921, 1.000, 1.000, 1.000, 1.000, 1.000, 0.772,
    0.842, 0.828, 0.947, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000,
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
    itself. ``reliability (68,)``: the mapping's per-point reliability in (0, 1]. ``jaw``: None, or
    ``(loop, ends)``, the scheme's points the jaw line lies on and where ibug 1, 9 and 17 lie along
    them: then the jaw's rows depend on the points (``jaw_blends``), and ``to_ibug68``'s jaw rows
    are only those of a frontal mean face.
    """

    name: str
    n_points: int
    to_ibug68: np.ndarray | None
    reliability: np.ndarray
    jaw: tuple[tuple[int, ...], tuple[float, float, float]] | None = None

    def blends(self, points: np.ndarray | None = None) -> np.ndarray | None:
        """``(68,n)``: the blend matrix for these ``points (n,2)`` (the jaw rows fitted to them)."""
        if self.to_ibug68 is None or self.jaw is None or points is None:
            return self.to_ibug68
        W = self.to_ibug68.copy()
        W[:17] = jaw_blends(points, *self.jaw)
        return W


def jaw_blends(points: np.ndarray, loop: Sequence[int], ends: Sequence[float]) -> np.ndarray:
    """``(17,n) float64``: the ibug jaw points (1-17) as blends of two neighbouring ``loop`` points.

    The annotation protocol spaces the jaw points evenly along the face's outline: ibug 1, 9 (the
    chin) and 17 lie at fixed places along the loop (``ends``: loop index plus fraction), ibug 2-8
    evenly between 1 and 9 and ibug 10-16 between 9 and 17, by arc length of the loop through the
    photo's ``points (n,2)``, so that a turned face's near side takes longer steps than its far
    side, as it does in a photo.
    """
    P = np.asarray(points, np.float64)
    idx = np.asarray(loop, np.intp)
    Q = P[idx]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))])
    k = np.arange(len(idx), dtype=np.float64)
    a, c, b = np.interp(np.asarray(ends, np.float64), k, s)
    want = np.concatenate([np.linspace(a, c, 9), np.linspace(c, b, 9)[1:]])
    f = np.interp(want, s, k) if s[-1] > 0 else np.interp(want, [0.0, 1.0], [ends[0], ends[0]])
    j = np.clip(np.floor(f).astype(np.intp), 0, len(idx) - 2)
    t = f - j
    W = np.zeros((17, P.shape[0]))
    rows = np.arange(17)
    np.add.at(W, (rows, idx[j]), 1.0 - t)
    np.add.at(W, (rows, idx[j + 1]), t)
    return W


SCHEMES: dict[str, Scheme] = {
    "ibug68": Scheme("ibug68", 68, None, np.ones(68)),
    "facemesh468": Scheme("facemesh468", 468, _blend_matrix(FACEMESH_TO_IBUG68, 468),
                          np.asarray(FACEMESH_IBUG68_RELIABILITY, np.float64),
                          (FACEMESH_JAW_LOOP, FACEMESH_JAW_ENDS)),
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
    return P.copy() if s.to_ibug68 is None else s.blends(P) @ P


def to_ibug68_confidence(confidence: np.ndarray, scheme: str,
                         points: np.ndarray | None = None) -> np.ndarray:
    """``(68,) float64``: ibug-68 confidences of per-point ``confidence (n,)`` in ``scheme`` (the
    blends of the points', times the mapping's reliability); ``points (n,2)`` place the jaw's
    blends where the scheme's depend on them (else those of a frontal mean face)."""
    s = _scheme(scheme)
    c = np.asarray(confidence, np.float64).reshape(-1)
    if c.shape != (s.n_points,):
        raise LandmarkError(f"{scheme}: expected {s.n_points} confidences, got {c.size}")
    if s.to_ibug68 is None:
        return c.copy()
    P = None if points is None else np.asarray(points, np.float64)
    if P is not None and P.shape != (s.n_points, 2):
        raise LandmarkError(f"{scheme}: expected ({s.n_points},2) points, got shape {P.shape}")
    return np.clip((s.blends(P) @ c) * s.reliability, 0.0, 1.0)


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
    "FACEMESH_JAW_ENDS",
    "FACEMESH_JAW_LOOP",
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
    "jaw_blends",
    "to_ibug68",
    "to_ibug68_confidence",
]
