"""Putting one photo's pixels into another without a visible seam: colour matching, a feathered
sub-pixel mask, and gradient-domain blending that cannot leave the pixel range.

- ``match_colour``: the carried pixels take the target's colour and tone by matching the mean and
  spread of CIE Lab lightness and of each chroma axis over a band (E. Reinhard, M. Ashikhmin,
  B. Gooch, P. Shirley, "Color Transfer between Images", IEEE CG&A 2001, in Lab rather than
  l-alpha-beta): a grey target (spread 0 on both chroma axes) gets grey pixels, a warm source in a
  cool photo takes the cool cast.
- ``feather``: a weight in [0, 1] per target pixel from the sub-pixel signed distance of its
  centre to the region's border, measured on a finer grid, so the edge follows the region's outline
  rather than the pixel grid (no stair steps) and fades in over ``width`` pixels.
- ``poisson_blend``: Poisson image editing (P. Pérez, M. Gangnet, A. Blake, "Poisson Image
  Editing", SIGGRAPH 2003), solved directly (sparse LU) rather than by OpenCV's ``seamlessClone``,
  which works in 8 bits and clips what overshoots (the white streak such a blend leaves where a
  bright seam lifts a bright source). The solution goes through ``shoulder``, the identity over
  the usual range with a smooth roll-off near 0 and 255 that never reaches them: the blend cannot
  clip, and at the seam (where it equals the target) it changes nothing. Guidance is chosen per
  edge between neighbouring pixels: the source's difference inside the region, the target's on
  the edges that cross the region's border or touch a part kept from the target (``keep``), or
  the larger of the two (mixed gradients, Pérez et al. section 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu


@dataclass(frozen=True)
class ColourMatch:
    """What ``match_colour`` did: per Lab channel, the band's means and the spread ratio applied.

    Attributes
    ----------
    source_mean, target_mean : (3,) float64, mean L, a, b of the band in the source and target
    scale : (3,) float64, the factor applied to each channel's deviation from its mean
    grey : whether the target is grey (chroma set to zero)
    band_pixels : number of pixels the statistics were taken over
    """

    source_mean: np.ndarray
    target_mean: np.ndarray
    scale: np.ndarray
    grey: bool
    band_pixels: int

    def to_dict(self) -> dict[str, object]:
        return {"space": "CIE Lab (D65)", "source_mean": self.source_mean.round(3).tolist(),
                "target_mean": self.target_mean.round(3).tolist(), "scale": self.scale.round(4).tolist(),
                "grey": self.grey, "band_pixels": self.band_pixels}


def to_lab(rgb: np.ndarray, top: float) -> np.ndarray:
    """``(..., 3) float32`` CIE Lab (L in 0..100) of RGB values ``(..., 3)`` in ``0..top``."""
    a = np.clip(np.asarray(rgb, np.float32) / np.float32(top), 0.0, 1.0)
    return cv2.cvtColor(a.reshape(-1, 1, 3), cv2.COLOR_RGB2Lab).reshape(a.shape)


def from_lab(lab: np.ndarray, top: float) -> np.ndarray:
    """``(..., 3) float32`` RGB in ``0..top`` of CIE Lab values (out-of-gamut colours clipped)."""
    a = np.asarray(lab, np.float32)
    rgb = cv2.cvtColor(a.reshape(-1, 1, 3), cv2.COLOR_Lab2RGB).reshape(a.shape)
    return np.clip(rgb, 0.0, 1.0) * np.float32(top)


def match_colour(source: np.ndarray, target: np.ndarray, band: np.ndarray, top: float, *,
                 grey: bool = False, lightness_range: tuple[float, float] = (0.6, 1.6),
                 chroma_range: tuple[float, float] = (0.0, 1.5)) -> tuple[np.ndarray, ColourMatch]:
    """Give ``source`` the Lab statistics of ``target`` over ``band``.

    Parameters
    ----------
    source, target : (h,w,3) float32 RGB in ``0..top`` (grey images as three equal channels)
    band : (h,w) bool, the pixels where both show the same surface (statistics are taken there)
    top : the largest pixel value (255 or 65535)
    grey : the target is grey: the result's chroma is zero (its three channels equal)
    lightness_range, chroma_range : bounds of the spread ratio applied to L and to a, b; the
        spread of a few hundred pixels is noisy, and a grey target's chroma spread is 0

    Returns ``(h,w,3) float32`` RGB in ``0..top`` and the ``ColourMatch`` applied.
    """
    Ls, Lt = to_lab(source, top), to_lab(target, top)
    n = int(band.sum())
    if n < 8:
        return source.astype(np.float32), ColourMatch(np.zeros(3), np.zeros(3), np.ones(3), grey, n)
    s, t = Ls[band].astype(np.float64), Lt[band].astype(np.float64)
    ms, mt = s.mean(axis=0), t.mean(axis=0)
    ss, st = s.std(axis=0), t.std(axis=0)
    ratio = st / np.maximum(ss, 1e-6)
    scale = np.array([np.clip(ratio[0], *lightness_range), *np.clip(ratio[1:], *chroma_range)])
    out = (Ls - ms.astype(np.float32)) * scale.astype(np.float32) + mt.astype(np.float32)
    if grey:
        out[..., 1:] = 0.0
        scale[1:] = 0.0
        mt[1:] = 0.0
    res = from_lab(out, top)
    if grey:
        res[...] = res[..., 1:2]  # exactly equal channels (the Lab round trip leaves ~1e-6)
    return res, ColourMatch(ms, mt, scale, grey, n)


def feather(signed_distance: np.ndarray, width: float) -> np.ndarray:
    """``(h,w) float32`` blend weight: 0 at and outside the border (distance <= 0), rising as a
    smoothstep to 1 at ``width`` pixels inside. ``signed_distance``: pixels, positive inside."""
    t = np.clip(np.asarray(signed_distance, np.float32) / np.float32(max(width, 1e-6)), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def shoulder(v: np.ndarray, top: float, knee: float = 16.0 / 255.0) -> np.ndarray:
    """A tone curve that cannot leave ``(0.5, top - 0.5)``: the identity between ``lo + k`` and
    ``hi - k`` (``lo, hi = 0.5, top - 0.5``, ``k = knee * top``), and beyond them an exponential
    shoulder (continuous with slope 1 at the knee) that approaches the bound but never reaches it.

    Rounding its values never gives 0 or ``top``: the film-like roll-off of highlights and shadows
    instead of the flat clipped patch a linear blend leaves where it overshoots.
    """
    lo, hi = 0.5, float(top) - 0.5
    k = knee * float(top)
    a = np.asarray(v, np.float64)
    up, dn = hi - k, lo + k
    out = a.copy()
    over, under = a > up, a < dn
    out[over] = hi - k * np.exp(-(a[over] - up) / k)
    out[under] = lo + k * np.exp((a[under] - dn) / k)
    return out


def poisson_blend(source: np.ndarray, target: np.ndarray, domain: np.ndarray, top: float, *,
                  mixed: bool = False, keep: np.ndarray | None = None,
                  weight: np.ndarray | None = None) -> np.ndarray:
    """Solve for the pixels of ``domain`` whose differences follow the guidance and whose border
    matches ``target`` (a sparse direct solve of the discrete Poisson equation), then pass them
    through ``shoulder``: the blend cannot push a pixel to 0 or ``top``.

    Parameters
    ----------
    source, target : (h,w) or (h,w,c) float, pixel values in ``0..top``; ``source`` is used on
        ``domain`` only (edges leaving the domain follow the target's differences)
    domain : (h,w) bool, the unknown pixels; the others are the target's (Dirichlet border); the
        image's own edge is a free (Neumann) border
    top : the largest pixel value (255 or 65535)
    mixed : per edge, the larger (over the channels) of the source's and the target's difference
    keep : (h,w) bool, pixels whose own and boundary edges follow the target (a part of the target
        that stays, e.g. its inner mouth, inside the blended region)
    weight : (h,w) float in [0, 1], how much each edge (the smaller weight of its two pixels)
        follows the source rather than the target: a ramp from 0 at the border to 1 inside hands
        the guidance over from the target's structure to the source's, so the region's border band
        keeps the target's tone (OpenCV's ``seamlessClone`` does the same over a fixed few pixels)

    Returns the blended image, ``target``'s shape, float64; equal to ``target`` outside ``domain``.
    """
    src = np.asarray(source, np.float64)
    tgt = np.asarray(target, np.float64)
    single = src.ndim == 2
    if single:
        src, tgt = src[..., None], tgt[..., None]
    out = tgt.copy()
    dom = np.asarray(domain, bool)
    if not dom.any():
        return out[..., 0] if single else out
    ys, xs = np.nonzero(dom)
    h, w = dom.shape
    y0, y1 = max(0, ys.min() - 1), min(h, ys.max() + 2)
    x0, x1 = max(0, xs.min() - 1), min(w, xs.max() + 2)
    box = np.s_[y0:y1, x0:x1]
    d = dom[box]
    fs, ft = src[box], tgt[box]
    kp = np.zeros_like(d) if keep is None else np.asarray(keep, bool)[box]
    wt = np.ones(d.shape) if weight is None else np.clip(np.asarray(weight, np.float64)[box], 0.0, 1.0)
    idx = np.full(d.shape, -1, np.int64)
    idx[d] = np.arange(int(d.sum()))
    n = int(d.sum())
    rows, cols, vals = [], [], []
    diag = np.zeros(n)
    rhs = np.zeros((n, fs.shape[2]))
    H, W = d.shape
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        # p: pixels of the domain with a neighbour q = p + (dy, dx) inside the box
        py = slice(max(0, -dy), H - max(0, dy))
        px = slice(max(0, -dx), W - max(0, dx))
        qy = slice(max(0, dy), H - max(0, -dy))
        qx = slice(max(0, dx), W - max(0, -dx))
        dp, ip, iq = d[py, px], idx[py, px], idx[qy, qx]
        gs = fs[py, px] - fs[qy, qx]
        gt = ft[py, px] - ft[qy, qx]
        use_t = kp[py, px] | kp[qy, qx]
        if mixed:
            use_t = use_t | (np.linalg.norm(gt, axis=2) > np.linalg.norm(gs, axis=2))
        # across the domain's border the target's difference: the source beyond the region is
        # whatever its photo shows there (hair, shadow, another part of the face), not a seam guide
        use_t = use_t | ~d[qy, qx] | ~np.isfinite(gs).all(axis=2)
        we = np.where(use_t, 0.0, np.minimum(wt[py, px], wt[qy, qx]))[..., None]
        g = we * np.where(use_t[..., None], 0.0, gs) + (1.0 - we) * gt
        sel = dp
        p = ip[sel]
        diag += np.bincount(p, minlength=n)
        np.add.at(rhs, p, g[sel])
        inner = sel & (iq >= 0)
        rows.append(ip[inner])
        cols.append(iq[inner])
        vals.append(-np.ones(int(inner.sum())))
        border = sel & (iq < 0) & ~d[qy, qx]
        np.add.at(rhs, ip[border], ft[qy, qx][border])
        # pixels beyond the box are outside the domain; the box edge is the image's edge only
        # where the box touches it, and there no neighbour is counted (Neumann)
    A = sp.csc_matrix((np.concatenate([*vals, diag]),
                       (np.concatenate([*rows, np.arange(n)]), np.concatenate([*cols, np.arange(n)]))),
                      shape=(n, n))
    u = splu(A).solve(rhs)
    res = out[box]
    res[d] = shoulder(u, top)
    out[box] = res
    return out[..., 0] if single else out
