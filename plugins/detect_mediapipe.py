"""The ``mediapipe`` landmark detector: BlazeFace face detection, then the 468-point FaceMesh.

Google MediaPipe's models, run with LiteRT (``ai-edge-litert``, the TensorFlow Lite runtime)
alone, written from their published descriptions (the model cards and the calculator options of
MediaPipe's face-detection and face-landmark graphs):

1. **BlazeFace** (Bazarevsky et al., "BlazeFace: Sub-millisecond Neural Face Detection on Mobile
   GPUs", 2019). The photo is letterboxed (scaled to fit, aspect kept, zero borders) into the
   model's square input, RGB in [-1, 1]. Each output row belongs to an SSD anchor
   (``anchor_centres``): 16 regressors (box centre offset and size, then 6 keypoints: the eyes,
   the nose tip, the mouth centre, the ear tragions) in input pixels relative to the anchor's
   centre, and a logit. Rows whose sigmoid score passes ``min_score`` are merged by weighted
   non-maximum suppression (``weighted_nms``): every box overlapping the best remaining one by
   more than ``nms_threshold`` (intersection over union) is averaged into it, weighted by score.
   The short-range model (128x128, faces within about 2 m) runs first; the full-range model
   (192x192, small or distant faces) runs when it finds none (``models="auto"``).
2. **FaceMesh** (Kartynnik et al., "Real-time Facial Surface Geometry from Monocular Video on
   Mobile GPUs", 2019). Each face's region is the detection box's centre, a square of 1.5 times
   its longer side, turned so that the line between the eye keypoints is horizontal
   (``face_crop``). That region is resampled to 192x192, RGB in [0, 1]; the model returns 468
   points ``(x, y, z)`` in crop pixels and a face-presence logit. The points are mapped back into
   the photo through the crop's transform. The region is then taken again from the previous
   pass's points (the eye corners for the angle, their bounding box for the size), as the
   face-mesh graph does from one video frame to the next, until it settles (``crop_tolerance``,
   at most ``crop_passes`` times): the settled region centres the face better than the
   detector's box and makes the result independent of it. With ``flip`` the last pass also runs
   on the mirrored crop, whose points, mirrored back and renumbered by ``FACEMESH_MIRROR`` (the
   left-right pairs of the canonical face model), are averaged with the direct ones.

Pixel coordinates follow the project's convention: x to the right, y down, the origin at the
top-left corner of the top-left pixel (a pixel's centre is at ``(j + 0.5, i + 0.5)``).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import math
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np

from igl_face.errors import IglFaceError, ModelError, PluginError
from igl_face.image.detection import (
    DETECTOR_MODEL_FILES,
    Detection,
    Detector,
    detector_model_dir,
    image_for_detection,
)
from igl_face.plugin import Param

SHORT_RANGE = {
    "file": "face_detection_short_range.tflite",
    "input_size": 128,
    "strides": (8, 16, 16, 16),
    "interpolated": True,
}
"""BlazeFace short range: four anchor layers (strides 8, 16, 16, 16), two anchors per layer and
cell (aspect ratio 1 and the interpolated scale): 16x16x2 + 8x8x6 = 896 anchors."""

FULL_RANGE = {
    "file": "face_detection_full_range.tflite",
    "input_size": 192,
    "strides": (4,),
    "interpolated": False,
}
"""BlazeFace full range: one anchor layer of stride 4, one anchor per cell: 48x48 = 2304 anchors."""

MESH_FILE = "face_landmark.tflite"
MESH_INPUT = 192
N_KEYPOINTS = 6
EYE_KEYPOINTS = (0, 1)
"""BlazeFace keypoints 0 and 1: the subject's right eye (image left) and left eye."""
MESH_EYE_CORNERS = (33, 263)
"""FaceMesh points at the subject's right and left outer eye corners (the tracking angle)."""
CROP_SCALE = 1.5

# Written by benchmarks/derive_facemesh_mirror.py from the geometry of MediaPipe's canonical face
# model (mirror x, nearest point; exact, one to one, an involution).
FACEMESH_MIRROR: tuple[int, ...] = (
    0, 1, 2, 248, 4, 5, 6, 249, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 250, 251, 252,
    253, 254, 255, 256, 257, 258, 259, 260, 261, 262, 263, 264, 265, 266, 267, 268, 269, 270,
    271, 272, 273, 274, 275, 276, 277, 278, 279, 280, 281, 282, 283, 284, 285, 286, 287, 288,
    289, 290, 291, 292, 293, 294, 295, 296, 297, 298, 299, 300, 301, 302, 303, 304, 305, 306,
    307, 308, 309, 310, 311, 312, 313, 314, 315, 316, 317, 318, 319, 320, 321, 322, 323, 94,
    324, 325, 326, 327, 328, 329, 330, 331, 332, 333, 334, 335, 336, 337, 338, 339, 340, 341,
    342, 343, 344, 345, 346, 347, 348, 349, 350, 351, 352, 353, 354, 355, 356, 357, 358, 359,
    360, 361, 362, 363, 364, 365, 366, 367, 368, 369, 370, 371, 372, 373, 374, 375, 376, 377,
    378, 379, 151, 152, 380, 381, 382, 383, 384, 385, 386, 387, 388, 389, 390, 164, 391, 392,
    393, 168, 394, 395, 396, 397, 398, 399, 175, 400, 401, 402, 403, 404, 405, 406, 407, 408,
    409, 410, 411, 412, 413, 414, 415, 416, 417, 418, 195, 419, 197, 420, 199, 200, 421, 422,
    423, 424, 425, 426, 427, 428, 429, 430, 431, 432, 433, 434, 435, 436, 437, 438, 439, 440,
    441, 442, 443, 444, 445, 446, 447, 448, 449, 450, 451, 452, 453, 454, 455, 456, 457, 458,
    459, 460, 461, 462, 463, 464, 465, 466, 467, 3, 7, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29,
    30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47, 48, 49, 50, 51, 52,
    53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63, 64, 65, 66, 67, 68, 69, 70, 71, 72, 73, 74, 75,
    76, 77, 78, 79, 80, 81, 82, 83, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 95, 96, 97, 98, 99,
    100, 101, 102, 103, 104, 105, 106, 107, 108, 109, 110, 111, 112, 113, 114, 115, 116, 117,
    118, 119, 120, 121, 122, 123, 124, 125, 126, 127, 128, 129, 130, 131, 132, 133, 134, 135,
    136, 137, 138, 139, 140, 141, 142, 143, 144, 145, 146, 147, 148, 149, 150, 153, 154, 155,
    156, 157, 158, 159, 160, 161, 162, 163, 165, 166, 167, 169, 170, 171, 172, 173, 174, 176,
    177, 178, 179, 180, 181, 182, 183, 184, 185, 186, 187, 188, 189, 190, 191, 192, 193, 194,
    196, 198, 201, 202, 203, 204, 205, 206, 207, 208, 209, 210, 211, 212, 213, 214, 215, 216,
    217, 218, 219, 220, 221, 222, 223, 224, 225, 226, 227, 228, 229, 230, 231, 232, 233, 234,
    235, 236, 237, 238, 239, 240, 241, 242, 243, 244, 245, 246, 247,
)
"""Per FaceMesh point, its mirror partner across the face's symmetry plane (the subject's right
outer eye corner 33 <-> left 263; points on the plane map to themselves)."""
_MIRROR = np.asarray(FACEMESH_MIRROR, np.intp)


# ---- BlazeFace: anchors, decoding, suppression ----------------------------------------------
def anchor_centres(input_size: int, strides: tuple[int, ...], interpolated: bool = True) -> np.ndarray:
    """``(n,2) float64``: SSD anchor centres ``(x, y)`` in [0, 1] of the model's square input.

    Consecutive layers of one stride share a feature map of ``ceil(input_size / stride)`` cells a
    side; each cell holds, for each of those layers, one anchor of aspect ratio 1 and, if
    ``interpolated``, one more of the interpolated scale. BlazeFace uses fixed-size anchors, so
    only the centres matter: the cell centre ``((x + 0.5) / w, (y + 0.5) / h)``. Anchors are
    ordered by feature map, then by row, column and anchor, as the model's outputs are.
    """
    out = []
    i = 0
    while i < len(strides):
        j = i
        while j < len(strides) and strides[j] == strides[i]:
            j += 1
        per_cell = (j - i) * (2 if interpolated else 1)
        cells = math.ceil(input_size / strides[i])
        c = (np.arange(cells, dtype=np.float64) + 0.5) / cells
        yy, xx = np.meshgrid(c, c, indexing="ij")
        xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
        out.append(np.repeat(xy, per_cell, axis=0))
        i = j
    return np.concatenate(out, axis=0)


def decode_boxes(raw: np.ndarray, anchors: np.ndarray, input_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes and keypoints of BlazeFace's regressors, in [0, 1] input coordinates.

    Parameters
    ----------
    raw : (n,16) float regressors: centre offset ``(dx, dy)``, size ``(w, h)``, then 6 keypoint
        offsets ``(dx, dy)``, all in input pixels, offsets relative to the anchor's centre
    anchors : (n,2) anchor centres in [0, 1] (``anchor_centres``)
    input_size : the model's input side in pixels

    Returns ``boxes (n,4) float64`` as ``(x0, y0, x1, y1)`` and ``keypoints (n,6,2) float64``.
    """
    r = np.asarray(raw, np.float64) / float(input_size)
    centre = r[:, 0:2] + anchors
    half = 0.5 * r[:, 2:4]
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    kp = r[:, 4 : 4 + 2 * N_KEYPOINTS].reshape(-1, N_KEYPOINTS, 2) + anchors[:, None, :]
    return boxes, kp


def sigmoid_scores(logits: np.ndarray) -> np.ndarray:
    """``(n,) float64`` scores ``1 / (1 + exp(-clip(logit, -100, 100)))``."""
    z = np.clip(np.asarray(logits, np.float64).reshape(-1), -100.0, 100.0)
    return 1.0 / (1.0 + np.exp(-z))


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(n,)``: intersection over union of ``box (4,)`` with each of ``boxes (n,4)`` (x0,y0,x1,y1)."""
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
    area = np.prod(np.clip(box[2:] - box[:2], 0.0, None))
    areas = np.prod(np.clip(boxes[:, 2:] - boxes[:, :2], 0.0, None), axis=1)
    union = area + areas - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def weighted_nms(
    boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray, threshold: float = 0.3
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Weighted non-maximum suppression (BlazeFace's "blending" variant).

    Repeatedly takes the highest-scoring remaining box; every remaining box whose intersection
    over union with it exceeds ``threshold`` (the box itself included) is removed and averaged
    into it, boxes and keypoints weighted by their scores. The merged detection keeps the best
    score. Returns ``[(box (4,), keypoints (k,2), score)]``, best first.
    """
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    boxes, keypoints, scores = boxes[order], keypoints[order], np.asarray(scores, np.float64)[order]
    out = []
    alive = np.ones(len(order), bool)
    for i in range(len(order)):
        if not alive[i]:
            continue
        cand = np.flatnonzero(alive)
        group = cand[box_iou(boxes[i], boxes[cand]) > threshold]
        group = np.union1d(group, [i])
        w = scores[group] / scores[group].sum()
        out.append((w @ boxes[group], np.tensordot(w, keypoints[group], axes=1), float(scores[i])))
        alive[group] = False
    return out


# ---- geometry of the model inputs ------------------------------------------------------------
def area_downscale(image: np.ndarray, f: int) -> np.ndarray:
    """The photo shrunk by the integer factor ``f`` by pixel-area averaging (OpenCV's fast path for
    integer factors). The last ``h % f`` rows and ``w % f`` columns are dropped, so that a pixel
    corner coordinate of the result times ``f`` is exactly the photo's."""
    if f <= 1:
        return image
    h, w = image.shape[:2]
    hh, ww = max(h // f, 1) * f, max(w // f, 1) * f
    return cv2.resize(np.ascontiguousarray(image[:hh, :ww]), (ww // f, hh // f), interpolation=cv2.INTER_AREA)


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The photo scaled to fit a ``size`` square (aspect kept, centred, zero borders).

    Returns ``square (size,size,3) uint8`` and ``A (2,3)``, the affine map from the square's
    pixel coordinates to the photo's (both with the top-left-corner origin): ``p = A @ [u, v, 1]``.
    Downscaling averages pixel areas, so that small inputs do not alias. (``find_faces`` shrinks
    the photo by an integer factor first, ``area_downscale``: five times faster on a 1280x1024
    photo; the box moves by a fraction of a pixel, which the crop passes make no matter.)
    """
    h, w = image.shape[:2]
    k = size / max(w, h)
    nw, nh = max(1, round(w * k)), max(1, round(h * k))
    interp = cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR
    small = cv2.resize(image, (nw, nh), interpolation=interp)
    ox, oy = (size - nw) // 2, (size - nh) // 2
    out = np.zeros((size, size, 3), np.uint8)
    out[oy : oy + nh, ox : ox + nw] = small
    kx, ky = w / nw, h / nh
    return out, np.array([[kx, 0.0, -ox * kx], [0.0, ky, -oy * ky]])


def face_crop(centre: np.ndarray, side: float, angle: float, size: int = MESH_INPUT) -> np.ndarray:
    """``A (2,3)``: the affine map from a ``size`` square crop's pixel coordinates to the photo's.

    The crop is a square of ``side`` photo pixels centred at ``centre (2,)``, its x axis along
    ``(cos angle, sin angle)`` in the photo (y down, so a positive angle turns clockwise on
    screen): ``p = centre + side * ((u / size - 1/2) ex + (v / size - 1/2) ey)``.
    """
    c, s = math.cos(angle), math.sin(angle)
    k = side / size
    R = np.array([[c, -s], [s, c]]) * k
    t = np.asarray(centre, np.float64) - R @ np.array([size / 2.0, size / 2.0])
    return np.column_stack([R, t])


def warp_crop(image: np.ndarray, A: np.ndarray, size: int) -> np.ndarray:
    """``(size,size,3) uint8``: the photo resampled through ``A`` (``face_crop``), zero outside.

    OpenCV indexes pixel centres at integers, the project's coordinates put them at half
    integers: the map OpenCV receives is ``T(-1/2) A T(+1/2)``. A crop much smaller than its
    region is resampled from an area-averaged copy of the photo, so that it does not alias.
    """
    k = math.hypot(A[0, 0], A[1, 0])
    src = image
    f = int(k / 1.5)
    if f >= 2:
        src = area_downscale(image, f)
        A = A / f
    M = A.copy()
    M[:, 2] += A[:, :2] @ np.array([0.5, 0.5]) - 0.5
    return cv2.warpAffine(src, M, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def apply_affine(A: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``(..., 2)``: points ``xy (..., 2)`` mapped by ``A (2,3)``."""
    return xy @ A[:, :2].T + A[:, 2]


# ---- the runtime -----------------------------------------------------------------------------
def _litert() -> Any:
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise PluginError(
            "detector plugin 'mediapipe' needs the LiteRT runtime: pip install \"igl-face[detect]\" "
            "(the ai-edge-litert package; wheels exist for Python 3.10-3.13)"
        ) from None
    return Interpreter


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@functools.lru_cache(maxsize=8)
def _interpreter(path: str, threads: int) -> Any:
    """One LiteRT interpreter per model file and thread count, for the whole process."""
    Interpreter = _litert()
    p = Path(path)
    want = DETECTOR_MODEL_FILES[p.name]
    try:
        got = _sha256(p)
    except OSError as exc:
        raise ModelError(f"{path}: cannot read the model file ({exc.strerror}); "
                         "run igl-face fetch-model detector") from None
    if got != want:
        raise ModelError(f"{path}: SHA-256 mismatch (expected {want}); the model file is corrupted or "
                         "not the pinned one: run igl-face fetch-model detector")
    try:
        with _quiet_stderr():
            it = Interpreter(model_path=path, num_threads=threads)
            it.allocate_tensors()
    except (ValueError, RuntimeError) as exc:
        raise ModelError(f"{path}: LiteRT cannot load the model: {exc}") from None
    return it


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence the runtime's native start-up banner (``INFO: Created TensorFlow Lite XNNPACK
    delegate``), written to file descriptor 2 by C++; Python exceptions still carry the errors."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class _Model:
    """A loaded model: its interpreter and tensor indices, by output shape."""

    def __init__(self, path: Path, threads: int) -> None:
        self.it = _interpreter(os.fspath(path), threads)
        self.input = self.it.get_input_details()[0]["index"]
        self.outputs = sorted(self.it.get_output_details(), key=lambda d: -int(np.prod(d["shape"])))

    def __call__(self, x: np.ndarray) -> list[np.ndarray]:
        self.it.set_tensor(self.input, x[None].astype(np.float32, copy=False))
        self.it.invoke()
        return [self.it.get_tensor(d["index"]) for d in self.outputs]


class MediaPipe(Detector):
    """Google MediaPipe's BlazeFace detector and 468-point FaceMesh, with LiteRT (offline).

    Parameters
    ----------
    models : ``"auto"`` (short-range model, then full-range when it finds no face), ``"short"``,
        ``"full"`` or ``"both"`` (every face either finds, merged)
    min_score : BlazeFace score threshold (0.5, as MediaPipe)
    nms_threshold : intersection over union above which detections are merged (0.3)
    min_presence : FaceMesh face-presence threshold; detections below it are dropped (0.5)
    crop_passes : at most this many FaceMesh passes after the first, each on the region of the
        previous pass's points
    crop_tolerance : the passes stop once the region moves by less than this fraction of its side
    flip : average the last pass with that of the mirrored crop (one more FaceMesh run)
    max_faces : at most this many faces, largest first (None: every face)
    threads : LiteRT threads (1: the machine's cores are shared)
    model_dir : folder of the ``.tflite`` files (None: ``IGL_FACE_DATA/detector``, then the cache)
    """

    name = "mediapipe"
    scheme = "facemesh468"
    schema: ClassVar[dict[str, Param]] = {
        "models": Param(str, "which BlazeFace models run (auto: short range, then full range if no face)",
                        choices=("auto", "short", "full", "both")),
        "min_score": Param(float, "BlazeFace score threshold", low=0.0, high=1.0),
        "nms_threshold": Param(float, "intersection over union above which detections merge",
                               low=0.0, high=1.0),
        "min_presence": Param(float, "FaceMesh face-presence threshold", low=0.0, high=1.0),
        "crop_passes": Param(int, "at most this many FaceMesh passes after the first, each on the "
                             "region of the previous pass's points", low=0, high=10),
        "crop_tolerance": Param(float, "the passes stop when the crop moves by less than this fraction "
                                "of its side", low=0.0, high=1.0),
        "flip": Param(bool, "average the last FaceMesh pass with that of the mirrored crop"),
        "max_faces": Param(int, "at most this many faces, largest first (None: all)", low=1,
                           optional=True),
        "threads": Param(int, "LiteRT threads", low=1, high=64),
        "model_dir": Param(str, "folder of the .tflite files (None: IGL_FACE_DATA/detector, then the "
                           "cache)", optional=True),
    }
    capabilities = frozenset({"facemesh468", "multi_face", "rotation"})

    def __init__(
        self,
        *,
        models: str = "auto",
        min_score: float = 0.5,
        nms_threshold: float = 0.3,
        min_presence: float = 0.5,
        crop_passes: int = 6,
        crop_tolerance: float = 0.005,
        flip: bool = True,
        max_faces: int | None = None,
        threads: int = 1,
        model_dir: str | None = None,
    ) -> None:
        self.models = models
        self.min_score = min_score
        self.nms_threshold = nms_threshold
        self.min_presence = min_presence
        self.crop_passes = crop_passes
        self.crop_tolerance = crop_tolerance
        self.flip = flip
        self.max_faces = max_faces
        self.threads = threads
        self.model_dir = model_dir

    # -- availability and models --
    @classmethod
    def unavailable(cls) -> str | None:
        try:
            _litert()
        except IglFaceError as exc:
            return str(exc)
        if detector_model_dir() is None:
            return ("the detector's model files are not found under IGL_FACE_DATA/detector or the cache: "
                    "run igl-face fetch-model detector")
        return None

    def _model(self, file: str) -> _Model:
        # Looking the folder up costs a few file-system calls; a detection runs the models up to
        # nine times, so a found file is remembered while the folder setting and IGL_FACE_DATA
        # stay (the interpreter itself is loaded once per process, ``_interpreter``).
        key = (file, self.model_dir, os.environ.get("IGL_FACE_DATA"))
        found = self.__dict__.setdefault("_found", {})
        if key not in found:
            folder = Path(self.model_dir) if self.model_dir else detector_model_dir()
            if folder is None or not (folder / file).is_file():
                where = os.fspath(folder / file) if folder else f"detector/{file}"
                raise ModelError(f"{where}: the detector's model file is missing; "
                                 "run igl-face fetch-model detector (or set IGL_FACE_DATA)")
            found[key] = folder / file
        return _Model(found[key], int(self.threads))

    # -- the two stages --
    def find_faces(self, rgb: np.ndarray, spec: dict) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """BlazeFace on an RGB uint8 photo: ``[(box (4,), keypoints (6,2), score)]`` in photo pixels."""
        n = spec["input_size"]
        model = self._model(spec["file"])
        # shrink by the largest integer factor first (OpenCV's fast pixel-area path), then letterbox
        f = max(1, max(rgb.shape[:2]) // n)
        square, A = letterbox(area_downscale(rgb, f), n)
        A = A * f
        x = square.astype(np.float32) * np.float32(1 / 127.5) - np.float32(1.0)
        raw, logits = model(x)
        anchors = _anchors(n, spec["strides"], spec["interpolated"])
        scores = sigmoid_scores(logits)
        keep = np.flatnonzero(scores >= self.min_score)
        if keep.size == 0:
            return []
        boxes, kp = decode_boxes(raw.reshape(-1, 4 + 2 * N_KEYPOINTS)[keep], anchors[keep], n)
        out = []
        for box, k, s in weighted_nms(boxes, kp, scores[keep], self.nms_threshold):
            corners = apply_affine(A, box.reshape(2, 2) * n).ravel()
            out.append((corners, apply_affine(A, k * n), s))
        return out

    def face_mesh(self, rgb: np.ndarray, A: np.ndarray, flip: bool = False) -> tuple[np.ndarray, float]:
        """FaceMesh on the crop ``A`` (``face_crop``): ``(468,3)`` photo pixels (z in x's unit,
        smaller nearer the camera) and the face-presence score.

        The model's points are crop pixel-index coordinates (the centre of crop pixel ``i`` at
        ``i``), as MediaPipe's graph reads them (its crop maps the region's corners to pixel
        indices ``0`` and ``size`` and its back-projection divides the points by ``size``): ``u +
        1/2`` in the project's crop coordinates. The mirror test agrees (a point and its mirrored
        prediction sum to about ``size - 1``, not ``size``), and with the passes settled this
        reading measured better on all three shared photos, the eyes most (the corner reading
        put them 0.004-0.010 eye-corner distances further off). With ``flip`` the mirrored crop
        runs too; its points, mirrored back (``size - 1 - u``) and renumbered by
        ``FACEMESH_MIRROR``, are averaged with the direct ones (test-time augmentation: left-right
        errors of the model cancel).
        """
        model = self._model(MESH_FILE)
        crop = warp_crop(rgb, A, MESH_INPUT)
        x = crop.astype(np.float32) * np.float32(1 / 255.0)
        pts, flag = model(x)
        P = pts.reshape(-1, 3).astype(np.float64)
        presence = float(sigmoid_scores(flag)[0])
        if flip:
            pts_f, flag_f = model(np.ascontiguousarray(x[:, ::-1]))
            F = pts_f.reshape(-1, 3).astype(np.float64)[_MIRROR]
            F[:, 0] = (MESH_INPUT - 1) - F[:, 0]
            P = 0.5 * (P + F)
            presence = 0.5 * (presence + float(sigmoid_scores(flag_f)[0]))
        xy = apply_affine(A, P[:, :2] + 0.5)
        z = P[:, 2] * math.hypot(A[0, 0], A[1, 0])
        return np.column_stack([xy, z]), presence

    def detect(self, image: np.ndarray) -> list[Detection]:
        ranges = {"auto": ("short",), "short": ("short",), "full": ("full",), "both": ("short", "full")}
        if self.models not in ranges:
            raise PluginError(f"detector plugin 'mediapipe': models must be auto, short, full or both, "
                              f"not {self.models!r}")
        rgb = image_for_detection(image)
        faces: list[tuple[np.ndarray, np.ndarray, float]] = []
        for r in ranges[self.models]:
            faces += self.find_faces(rgb, SHORT_RANGE if r == "short" else FULL_RANGE)
        if not faces and self.models == "auto":
            faces = self.find_faces(rgb, FULL_RANGE)
        if len(ranges[self.models]) > 1 and faces:
            b = np.array([f[0] for f in faces])
            faces = weighted_nms(b, np.array([f[1] for f in faces]), np.array([f[2] for f in faces]),
                                 self.nms_threshold)
        out = []
        for box, kp, score in faces:
            d = self._mesh_detection(rgb, box, kp, score)
            if d is not None:
                out.append(d)
        out.sort(key=lambda d: -d.area)
        return out[: self.max_faces] if self.max_faces is not None else out

    def _mesh_detection(self, rgb: np.ndarray, box: np.ndarray, kp: np.ndarray,
                        score: float) -> Detection | None:
        eyes = kp[list(EYE_KEYPOINTS)]
        angle = math.atan2(eyes[1, 1] - eyes[0, 1], eyes[1, 0] - eyes[0, 0])
        centre = 0.5 * (box[:2] + box[2:])
        side = CROP_SCALE * float(max(box[2] - box[0], box[3] - box[1]))
        # Each pass takes its crop from the previous pass's points, until the crop moves by less
        # than ``crop_tolerance`` of its side (or ``crop_passes`` passes); the mirrored crop runs
        # on the last pass only. The presence is judged on the last pass: the detector's box can
        # give a first crop poor enough for a real face to score below the threshold.
        A = face_crop(centre, side, angle)
        P, presence = self.face_mesh(rgb, A, self.flip and self.crop_passes == 0)
        for k in range(self.crop_passes):
            if not np.isfinite(P).all():
                return None
            B = _crop_from_points(P[:, :2])
            last = k == self.crop_passes - 1 or crop_change(A, B) < self.crop_tolerance
            P, presence = self.face_mesh(rgb, B, self.flip and last)
            A = B
            if last:
                break
        if presence < self.min_presence:
            return None
        return Detection(box=box, score=score, landmarks=P[:, :2], scheme=self.scheme,
                         confidence=np.full(P.shape[0], presence), depth=P[:, 2], keypoints=kp)


def crop_change(A: np.ndarray, B: np.ndarray) -> float:
    """How far crop ``B`` is from crop ``A`` (both ``face_crop`` maps), relative to ``A``'s side:
    the larger of the centres' distance over the side and the sides' relative difference."""
    ka, kb = math.hypot(A[0, 0], A[1, 0]), math.hypot(B[0, 0], B[1, 0])
    half = np.array([MESH_INPUT / 2.0, MESH_INPUT / 2.0])
    shift = float(np.linalg.norm(apply_affine(A, half) - apply_affine(B, half))) / (ka * MESH_INPUT)
    return max(shift, abs(kb / ka - 1.0))


def _crop_from_points(xy: np.ndarray) -> np.ndarray:
    """The FaceMesh crop from a previous pass's points: the angle of the outer eye corners, the
    centre and longer side of the points' bounding box in that rotated frame, times 1.5.

    (MediaPipe's face-landmark graph takes the box in the photo's axes and turns it by the same
    angle; for an upright face the two agree, for a turned one this box is the tighter, and the
    two measured alike on the shared photos.)"""
    a, b = xy[list(MESH_EYE_CORNERS)]
    angle = math.atan2(b[1] - a[1], b[0] - a[0])
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, s], [-s, c]])  # photo -> rotated frame
    q = xy @ R.T
    lo, hi = q.min(axis=0), q.max(axis=0)
    centre = R.T @ (0.5 * (lo + hi))
    return face_crop(centre, CROP_SCALE * float(max(hi - lo)), angle)


@functools.lru_cache(maxsize=4)
def _anchors(n: int, strides: tuple[int, ...], interpolated: bool) -> np.ndarray:
    a = anchor_centres(n, strides, interpolated)
    a.setflags(write=False)
    return a
