"""The inner mouth (the lip opening: teeth, tongue, shadow) as a part of its own in a mouth swap.

The two photos' lip openings are measured from their inner-lip landmarks (ibug 61-68), which
follow the photo, rather than from the fitted model's mouth hole (the model's lips rarely close
completely, so its hole shows a band of lip in a closed mouth). Four cases, for a swap that keeps
the target's expression (with the source's expression carried, the openings agree by construction
and the source's inside, or its closed lips, are used):

- both open: the target's opening shows the source's inside (the cap of the mouth hole maps to
  the source's cap);
- an open target, a closed source: the source has no inside to show, so the target keeps its own
  teeth: the pixels inside its inner-lip outline follow the target's gradients in the blend;
- a closed target, an open source: the target's lips meet where the source's are apart; the
  pixels of the target's mouth hole, which would show a sliver of the source's teeth or shadow,
  take the source's lip colour from either side instead, and the target's own lip line (a thin
  band along its inner-lip outline) follows the target's gradients;
- both closed: the source's lips; what remains of the target geometry's mouth hole (a fitted
  model's lips rarely meet exactly) takes the lip colour from either side, not the source photo's
  pixels at the hole's position, which jump at the hole's pixel-stepped edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt

INNER_LIP = np.arange(60, 68)
"""0-based ibug indices of the inner lip outline (ibug 61-68), in order around the opening."""
OPEN_PIXELS = 2.0
"""A lip opening narrower than this (target pixels) counts as closed: it has no inside to show."""


def lip_opening(landmarks: np.ndarray) -> float:
    """The lip opening of a photo in its pixels: the mean distance between the upper and lower
    inner-lip landmarks facing each other (ibug 62-68, 63-67, 64-66); NaN if they are missing."""
    L = np.asarray(landmarks, np.float64)
    d = np.linalg.norm(L[[61, 62, 63]] - L[[67, 66, 65]], axis=1)
    d = d[np.isfinite(d)]
    return float(d.mean()) if d.size else float("nan")


def _outline_mask(landmarks: np.ndarray, size: tuple[int, int], thickness: float = 0.0) -> np.ndarray:
    """Pixels inside the inner-lip outline (``thickness`` 0) or along it (a band that wide)."""
    w, h = size
    P = np.asarray(landmarks, np.float64)[INNER_LIP]
    m = np.zeros((h, w), np.uint8)
    if not np.isfinite(P).all():
        return m.astype(bool)
    pts = np.round((P - 0.5) * 16).astype(np.int32)  # pixel corners -> OpenCV centres, 4 bits of subpixel
    if thickness > 0:
        cv2.polylines(m, [pts], True, 1, max(1, round(thickness)), cv2.LINE_8, 4)
    else:
        cv2.fillPoly(m, [pts], 1, cv2.LINE_8, 4)
    return m.astype(bool)


@dataclass(frozen=True, eq=False)
class InnerMouth:
    """How the target's inner mouth is filled.

    Attributes
    ----------
    case : "source inside", "target teeth", "source lips over the target's lip line", "source lips"
    keep : (h,w) bool, pixels that follow the target's gradients in the blend
    refill : (h,w) bool, pixels whose carried colour is taken from the nearest carried lip pixels
    target_opening, source_opening : the photos' lip openings in target pixels
    """

    case: str
    keep: np.ndarray
    refill: np.ndarray
    target_opening: float
    source_opening: float

    def to_dict(self) -> dict[str, object]:
        return {"case": self.case, "target_opening_px": round(self.target_opening, 3),
                "source_opening_px": round(self.source_opening, 3),
                "kept_from_target_px": int(self.keep.sum()), "refilled_px": int(self.refill.sum())}


def plan_inner_mouth(target_lm: np.ndarray, source_lm: np.ndarray, source_scale: float, cap: np.ndarray,
                     mask: np.ndarray, carried: bool, mouth_width: float) -> InnerMouth:
    """Decide how the target's inner mouth is filled (the module docstring's cases).

    Parameters
    ----------
    target_lm, source_lm : (68,2) float64 landmarks of the two photos
    source_scale : source pixels per target pixel over the region
    cap : (h,w) bool, target pixels on the mouth hole's cap of the geometry used
    mask : (h,w) bool, the replaced pixels
    carried : the source's expression was carried onto the target (the openings then agree)
    mouth_width : the target's mouth width in pixels (sets the lip line's width)
    """
    h, w = mask.shape
    t_open = lip_opening(target_lm)
    s_open = lip_opening(source_lm) / max(source_scale, 1e-9)
    none = np.zeros_like(mask)
    closed_lips = cap & mask  # the source has no inside: the cap takes the lips either side
    if carried or not (np.isfinite(t_open) and np.isfinite(s_open)):
        if np.isfinite(s_open) and s_open >= OPEN_PIXELS:
            return InnerMouth("source inside", none, none, t_open, s_open)
        return InnerMouth("source lips", none, closed_lips, t_open, s_open)
    t_is, s_is = t_open >= OPEN_PIXELS, s_open >= OPEN_PIXELS
    if t_is and s_is:
        return InnerMouth("source inside", none, none, t_open, s_open)
    if t_is:
        keep = _outline_mask(target_lm, (w, h)) & mask
        return InnerMouth("target teeth", keep, none, t_open, s_open)
    if s_is:
        line = _outline_mask(target_lm, (w, h), max(2.0, 0.02 * mouth_width)) & mask
        return InnerMouth("source lips over the target's lip line", line, cap & mask & ~line, t_open, s_open)
    return InnerMouth("source lips", none, closed_lips, t_open, s_open)


def refill(values: np.ndarray, holes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``values (h,w[,c])`` with each pixel of ``holes`` set to its nearest pixel of ``valid & ~holes``
    (Euclidean), then smoothed over the holes by a 3x3 box so no seam runs between the two lips."""
    out = values.copy()
    src = valid & ~holes
    if not holes.any() or not src.any():
        return out
    _, (iy, ix) = distance_transform_edt(~src, return_indices=True)
    out[holes] = values[iy[holes], ix[holes]]
    smooth = cv2.blur(out, (3, 3))
    out[holes] = smooth[holes]
    return out
