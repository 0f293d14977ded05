"""Where each target pixel's surface point lies in the source photo, for the mouth swap.

Both photos are fitted with one model, so a target pixel's surface point (triangle and barycentric
coordinates of the target fit's projection) has a position in the source photo (the same point of
the source fit's projection). The target's region is sampled ``SUPERSAMPLE`` times finer than its
pixels, so its outline is known to a fraction of a pixel; a depth test in the source says whether
the point is visible there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.ndimage import binary_fill_holes

from igl_face.image.raster import Raster, interpolate, rasterize

SUPERSAMPLE = 5
"""Samples per pixel side for the region's outline (odd, so one sample sits on each pixel centre)."""


@dataclass(frozen=True, eq=False)
class Correspondence:
    """Where each target pixel's surface point is in the source, on the pixel grid and finer."""

    pos: np.ndarray  # (h,w,3) source x, y, depth per target pixel (NaN off the mesh)
    in_region: np.ndarray  # (h,w) bool: centre on a region face (fitted and carried geometry)
    inside: np.ndarray  # ... and its source point inside the source photo
    visible: np.ndarray  # ... and visible there
    mask: np.ndarray  # (h,w) bool: the region to replace (centre strictly inside the outline)
    distance: np.ndarray  # (h,w) float32: sub-pixel distance of the centre to the outline (0 outside)
    inner: np.ndarray  # (h,w) bool: centre on the mouth cap (the lip opening) of the target geometry


def correspondence(rt_img: np.ndarray, r0_img: np.ndarray | None, Fc: np.ndarray, rs: Raster,
                    Vs_img: np.ndarray, rfaces: np.ndarray, n_model_faces: int, size: tuple[int, int],
                    tol: float, k: int = SUPERSAMPLE) -> Correspondence:
    """Sample the target's region ``k`` times finer than its pixels and find each sample's source point.

    ``rt_img``/``r0_img``: the capped target geometry (carried, fitted or None) in image space. The
    region is the samples on region faces of both geometries whose source point lies in the source
    photo and is visible there (depth test; hidden samples enclosed by visible ones are kept). Its
    outline is sub-pixel: ``distance`` is the distance from each pixel centre to it, measured on the
    fine grid (exact to about ``1/k`` pixel), so a feather built from it has no stair steps.
    """
    tw, th = size
    sh, sw = rs.face_id.shape
    coarse = np.isin(rasterize(rt_img, Fc, (tw, th)).face_id, rfaces)
    ys, xs = np.nonzero(coarse)
    pos_full = np.full((th, tw, 3), np.nan)
    if xs.size == 0:
        z = np.zeros((th, tw), bool)
        return Correspondence(pos_full, z, z, z, z, np.zeros((th, tw), np.float32), z)
    x0, y0 = max(0, xs.min() - 2), max(0, ys.min() - 2)
    x1, y1 = min(tw, xs.max() + 3), min(th, ys.max() + 3)
    W, H = (x1 - x0) * k, (y1 - y0) * k

    def fine(V: np.ndarray) -> Raster:
        Vf = np.array(V, np.float64)
        Vf[:, 0] = (Vf[:, 0] - x0) * k
        Vf[:, 1] = (Vf[:, 1] - y0) * k
        return rasterize(Vf, Fc, (W, H))

    rt = fine(rt_img)
    in_region = np.isin(rt.face_id, rfaces)
    r0 = fine(r0_img) if r0_img is not None else rt
    if r0_img is not None:
        in_region &= np.isin(r0.face_id, rfaces)
    pos = interpolate(rt, Vs_img)
    inside = in_region & (pos[..., 0] >= 0) & (pos[..., 0] < sw) & (pos[..., 1] >= 0) & (pos[..., 1] < sh)
    visible = inside.copy()
    visible[inside] = visible_in_source(rs, pos[inside], tol)
    kc = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
    closed = visible | ((cv2.morphologyEx(visible.astype(np.uint8), cv2.MORPH_CLOSE, kc) > 0) & inside)
    region = binary_fill_holes(closed) & inside
    dist = cv2.distanceTransform(np.pad(region, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    sd = np.where(region, (dist - 0.5) / k, 0.0).astype(np.float32)
    cap_t = rt.face_id >= n_model_faces
    c = k // 2  # the fine sample on each pixel centre

    def pixels(a: np.ndarray, fill: Any = False) -> np.ndarray:
        full = np.full((th, tw, *a.shape[2:]), fill, a.dtype)
        full[y0:y1, x0:x1] = a[c::k, c::k]
        return full

    distance = pixels(sd, np.float32(0.0))
    return Correspondence(
        pos=pixels(pos, np.nan), in_region=pixels(in_region), inside=pixels(inside),
        visible=pixels(visible), mask=distance > 0, distance=distance,
        inner=pixels(cap_t) & (distance > 0))


def source_scale(pos: np.ndarray, mask: np.ndarray) -> float:
    """Median linear scale of the map from target pixels to source pixels over ``mask``
    (the square root of its Jacobian determinant, by central differences)."""
    gy_x, gx_x = np.gradient(pos[..., 0])
    gy_y, gx_y = np.gradient(pos[..., 1])
    det = np.abs(gx_x * gy_y - gy_x * gx_y)
    ok = mask & np.isfinite(det)
    return float(np.sqrt(np.median(det[ok]))) if ok.sum() >= 4 else 1.0


def low_pass(src: np.ndarray, pos: np.ndarray, mask: np.ndarray, s: float) -> np.ndarray:
    """The part of ``src`` under the region, Gaussian-filtered before it is sampled ``s`` times
    more sparsely than its pixels, so the smaller copy does not alias: sigma ``sqrt(s^2 - 1) / 2``
    source pixels, the blur that turns a pixel's footprint (a Gaussian of sigma about 1/2) into
    that of a target pixel (``s / 2``), about OpenCV's ``pyrDown`` kernel at ``s = 2``. Other pixels
    as they were."""
    sigma = 0.5 * float(np.sqrt(max(s * s - 1.0, 0.0)))
    h, w = src.shape[:2]
    p = pos[mask]
    r = int(np.ceil(4 * sigma)) + 2
    x0, x1 = max(0, int(np.nanmin(p[:, 0])) - r), min(w, int(np.nanmax(p[:, 0])) + r + 1)
    y0, y1 = max(0, int(np.nanmin(p[:, 1])) - r), min(h, int(np.nanmax(p[:, 1])) + r + 1)
    out = src.copy()
    out[y0:y1, x0:x1] = cv2.GaussianBlur(np.ascontiguousarray(src[y0:y1, x0:x1]), (0, 0), sigma,
                                         borderType=cv2.BORDER_REFLECT)
    return out


def is_grey(col: np.ndarray) -> bool:
    """A grey image: one plane, or three planes equal everywhere (grey stored as colour)."""
    if col.ndim == 2:
        return True
    return bool(np.array_equal(col[..., 0], col[..., 1]) and np.array_equal(col[..., 1], col[..., 2]))


def visible_in_source(rs: Raster, pos: np.ndarray, tol: float) -> np.ndarray:
    """Whether each source point ``pos (k,3)`` (x, y, depth) is the nearest surface in the source.

    The front surface's depth is taken on the plane of the triangle the source raster shows at
    that pixel, evaluated at the point's exact position, so a slanted surface is not mistaken for
    an occluder by the sub-pixel offset between the point and the pixel centre.
    """
    h, w = rs.depth.shape
    x, y = pos[:, 0], pos[:, 1]
    c = np.clip(np.floor(x).astype(np.int64), 0, w - 1)
    r = np.clip(np.floor(y).astype(np.int64), 0, h - 1)
    fid = rs.face_id[r, c]
    hit = fid >= 0
    T = rs.V[rs.F[np.where(hit, fid, 0)]]  # (k, corner, xyz)
    e1, e2 = T[..., 1, :] - T[..., 0, :], T[..., 2, :] - T[..., 0, :]
    det = e1[..., 0] * e2[..., 1] - e2[..., 0] * e1[..., 1]
    det = np.where(det == 0, 1.0, det)
    dx, dy = x - T[..., 0, 0], y - T[..., 0, 1]
    u = (dx * e2[..., 1] - e2[..., 0] * dy) / det
    v = (e1[..., 0] * dy - dx * e1[..., 1]) / det
    front = np.where(hit, T[..., 0, 2] + u * e1[..., 2] + v * e2[..., 2], -np.inf)
    return pos[:, 2] >= front - tol
