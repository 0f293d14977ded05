"""Texture extraction: the photo's colours on the fitted face, in the model's texture layout.

``extract_texture(result, image)`` returns an RGBA texture map ("isomap" in eos) in the model's
UV layout (``MorphableModel.texcoords``; the Surrey Face Model ships one). For every texel it finds
the surface point the texel maps to (a rasterisation of the UV layout, cached per model and size),
projects it with the fitted camera, and keeps it when

- it is visible: a depth test against the z-buffer of the fitted mesh rendered into the photo
  (``igl_face.raster``), per texel, so that only what is truly behind the nose is dropped;
- it faces the camera within ``max_angle`` (the angle between the interpolated surface normal and
  the direction to the viewer).

Colours are sampled from a box-filtered mip pyramid of the photo (trilinear: the level follows
the texel's footprint in the photo, the larger singular value of the UV-to-image map of its
triangle, so a face that is small in the photo is area-averaged rather than aliased), premultiplied
by the fitted mesh's coverage mask eroded by one pixel (silhouette pixels of a photo mix face and
background), so that background pixels never bleed into the silhouette; alpha also fades over the
last pixels inside the fitted face's outline (bilinear in its distance transform, so the border
is smooth rather than the pixel stairs of the mask magnified into the texture).
The alpha channel ramps from 255 to 0 (linearly in the cosine of the view angle) over the last
``ramp`` degrees before ``max_angle``; the
optional weight (``return_weight=True``) is that ramp times the cosine of the view angle, which
``merge_textures`` uses to blend the textures of several photos so that each texel comes mostly
from the photo that sees it most frontally (Huber et al., VISAPP 2016, section 4; eos's
``extract_texture`` keeps whole triangles whose three vertices pass the depth test instead).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import Any

import cv2
import numba
import numpy as np

from igl_face.errors import IglFaceError, ImageError, ModelError
from igl_face.image.raster import rasterize

MAX_LEVELS = 10


class _UVLayout:
    """The rasterised UV layout of one model at one texture size: which triangle, at which
    barycentric coordinates, covers each texel centre.

    ``index (K,) int32`` flat texel index, ``face (K,) int32`` its triangle, ``bary (K,3) float32``,
    grouped by triangle: triangle ``f``'s texels are ``starts[f]:starts[f + 1]``.
    """

    def __init__(self, texcoords: np.ndarray, F: np.ndarray, size: int) -> None:
        Vu = np.column_stack([texcoords * size, np.zeros(len(texcoords))])
        r = rasterize(Vu, F, (size, size))
        flat = r.face_id.ravel()
        index = np.flatnonzero(flat >= 0)
        face = flat[index]
        order = np.argsort(face, kind="stable")  # texels grouped by triangle, raster order within
        self.index = np.ascontiguousarray(index[order], np.int32)
        self.face = np.ascontiguousarray(face[order], np.int32)
        self.bary = np.ascontiguousarray(r.bary.reshape(-1, 3)[self.index], np.float32)
        self.starts = np.searchsorted(self.face, np.arange(len(F) + 1)).astype(np.int64)
        self.uv = np.ascontiguousarray(texcoords * size)
        self.size = size


_LAYOUTS: weakref.WeakKeyDictionary[Any, dict[int, _UVLayout]] = weakref.WeakKeyDictionary()


def uv_layout(model: Any, size: int) -> _UVLayout:
    """The model's rasterised UV layout at ``size`` (cached while the model lives)."""
    per = _LAYOUTS.setdefault(model, {})
    lay = per.get(size)
    if lay is None:
        if len(per) > 4:
            per.clear()
        lay = per[size] = _UVLayout(model.texcoords, model.faces, size)
    return lay


@numba.njit(cache=True, fastmath=True, inline="always")
def _bilinear(pyr: np.ndarray, off: int, w: int, h: int, u: float,
              v: float) -> tuple[float, float, float, float]:  # pragma: no cover
    """Bilinear sample (edge-clamped) of level ``(h,w,4)`` stored at ``pyr[off:]``."""
    j0 = math.floor(u)
    i0 = math.floor(v)
    fx = u - j0
    fy = v - i0
    ja = min(max(j0, 0), w - 1)
    jb = min(max(j0 + 1, 0), w - 1)
    ia = min(max(i0, 0), h - 1)
    ib = min(max(i0 + 1, 0), h - 1)
    w00 = (1.0 - fx) * (1.0 - fy)
    w01 = fx * (1.0 - fy)
    w10 = (1.0 - fx) * fy
    w11 = fx * fy
    a = off + (ia * w + ja) * 4
    b = off + (ia * w + jb) * 4
    c = off + (ib * w + ja) * 4
    d = off + (ib * w + jb) * 4
    return (w00 * pyr[a] + w01 * pyr[b] + w10 * pyr[c] + w11 * pyr[d],
            w00 * pyr[a + 1] + w01 * pyr[b + 1] + w10 * pyr[c + 1] + w11 * pyr[d + 1],
            w00 * pyr[a + 2] + w01 * pyr[b + 2] + w10 * pyr[c + 2] + w11 * pyr[d + 2],
            w00 * pyr[a + 3] + w01 * pyr[b + 3] + w10 * pyr[c + 3] + w11 * pyr[d + 3])


@numba.njit(cache=True, fastmath=True)
def _texture_kernel(starts: np.ndarray, index: np.ndarray, bary: np.ndarray, F: np.ndarray,
                    xy: np.ndarray, depth: np.ndarray, nrm: np.ndarray, view: np.ndarray,
                    level: np.ndarray, zbuf: np.ndarray, inside: np.ndarray, x0: float, y0: float,
                    pyr: np.ndarray,
                    offs: np.ndarray, ws: np.ndarray, hs: np.ndarray, tol: float, cos_max: float,
                    ramp: float, out: np.ndarray, weight: np.ndarray) -> None:  # pragma: no cover
    zh, zw = zbuf.shape
    n_levels = offs.shape[0]
    for f in range(F.shape[0]):
        k0, k1 = starts[f], starts[f + 1]
        if k0 == k1:
            continue
        i0, i1, i2 = F[f, 0], F[f, 1], F[f, 2]
        n0x, n0y, n0z = nrm[i0, 0], nrm[i0, 1], nrm[i0, 2]
        n1x, n1y, n1z = nrm[i1, 0], nrm[i1, 1], nrm[i1, 2]
        n2x, n2y, n2z = nrm[i2, 0], nrm[i2, 1], nrm[i2, 2]
        v0x, v0y, v0z = view[i0, 0], view[i0, 1], view[i0, 2]
        v1x, v1y, v1z = view[i1, 0], view[i1, 1], view[i1, 2]
        v2x, v2y, v2z = view[i2, 0], view[i2, 1], view[i2, 2]
        p0x, p1x, p2x = xy[i0, 0] - x0, xy[i1, 0] - x0, xy[i2, 0] - x0
        p0y, p1y, p2y = xy[i0, 1] - y0, xy[i1, 1] - y0, xy[i2, 1] - y0
        d0, d1, d2 = depth[i0], depth[i1], depth[i2]
        lev = min(max(level[f], 0.0), n_levels - 1.0)
        l0 = int(lev)
        t = lev - l0
        two = t > 0.0 and l0 + 1 < n_levels
        sc0 = 1.0 / (1 << l0)
        sc1 = 0.5 * sc0
        off0, w0, h0 = offs[l0], ws[l0], hs[l0]
        l1 = min(l0 + 1, n_levels - 1)
        off1, w1, h1 = offs[l1], ws[l1], hs[l1]
        for k in range(k0, k1):
            b0, b1, b2 = bary[k, 0], bary[k, 1], bary[k, 2]
            nx = b0 * n0x + b1 * n1x + b2 * n2x
            ny = b0 * n0y + b1 * n1y + b2 * n2y
            nz = b0 * n0z + b1 * n1z + b2 * n2z
            vx = b0 * v0x + b1 * v1x + b2 * v2x
            vy = b0 * v0y + b1 * v1y + b2 * v2y
            vz = b0 * v0z + b1 * v1z + b2 * v2z
            nn = math.sqrt((nx * nx + ny * ny + nz * nz) * (vx * vx + vy * vy + vz * vz))
            if nn == 0.0:
                continue
            c = (nx * vx + ny * vy + nz * vz) / nn
            if c <= cos_max:
                continue
            x = b0 * p0x + b1 * p1x + b2 * p2x
            y = b0 * p0y + b1 * p1y + b2 * p2y
            if x < 0.0 or y < 0.0:
                continue
            px = int(x)
            py = int(y)
            if px >= zw or py >= zh:
                continue
            if b0 * d0 + b1 * d1 + b2 * d2 < zbuf[py, px] - tol:
                continue
            r0, g0, c0, m = _bilinear(pyr, off0, w0, h0, x * sc0 - 0.5, y * sc0 - 0.5)
            if two:
                r1, g1, c1, m1 = _bilinear(pyr, off1, w1, h1, x * sc1 - 0.5, y * sc1 - 0.5)
                r0 += t * (r1 - r0)
                g0 += t * (g1 - g0)
                c0 += t * (c1 - c0)
                m += t * (m1 - m)
            if m < 1e-3:
                continue
            # how far inside the fitted face's image the point lies (pixels, bilinear in the distance
            # transform: smooth, where the coverage mask itself would give pixel stairs)
            dx, dy = x - 0.5, y - 0.5
            jx = min(max(math.floor(dx), 0), zw - 2)
            jy = min(max(math.floor(dy), 0), zh - 2)
            fx = min(max(dx - jx, 0.0), 1.0)
            fy = min(max(dy - jy, 0.0), 1.0)
            din = ((1 - fx) * (1 - fy) * inside[jy, jx] + fx * (1 - fy) * inside[jy, jx + 1]
                   + (1 - fx) * fy * inside[jy + 1, jx] + fx * fy * inside[jy + 1, jx + 1])
            a = min(max((c - cos_max) * ramp, 0.0), 1.0) * min(max((din - 1.0) / 1.5, 0.0), 1.0)
            if a < 0.5 / 255.0:
                continue
            j = index[k]
            sc = 255.0 / m
            out[j, 0] = np.uint8(min(r0 * sc + 0.5, 255.0))
            out[j, 1] = np.uint8(min(g0 * sc + 0.5, 255.0))
            out[j, 2] = np.uint8(min(c0 * sc + 0.5, 255.0))
            out[j, 3] = np.uint8(a * 255.0 + 0.5)
            weight[j] = a * c


@numba.njit(cache=True)
def _pad_kernel(tex: np.ndarray, size: int, passes: int) -> None:  # pragma: no cover
    """Spread the colours of the texels with alpha > 0 ``passes`` texels outwards, in place: each
    pass gives every empty texel beside a filled one the mean of its filled 4-neighbours."""
    n = size * size
    filled = np.zeros(n, np.uint8)
    for j in range(n):
        if tex[j, 3] > 0:
            filled[j] = 2
    front = np.empty(n, np.int64)
    nf = 0
    for j in range(n):
        if filled[j] == 0:
            r, c = j // size, j % size
            if ((c > 0 and filled[j - 1]) or (c < size - 1 and filled[j + 1])
                    or (r > 0 and filled[j - size]) or (r < size - 1 and filled[j + size])):
                front[nf] = j
                nf += 1
                filled[j] = 1
    nxt = np.empty(n, np.int64)
    for _ in range(passes):
        for i in range(nf):
            j = front[i]
            r, c = j // size, j % size
            cnt = 0
            acc0 = 0
            acc1 = 0
            acc2 = 0
            for q, ok in ((j - 1, c > 0), (j + 1, c < size - 1), (j - size, r > 0), (j + size, r < size - 1)):
                if ok and filled[q] == 2:
                    cnt += 1
                    acc0 += tex[q, 0]
                    acc1 += tex[q, 1]
                    acc2 += tex[q, 2]
            if cnt:
                tex[j, 0] = (acc0 + cnt // 2) // cnt
                tex[j, 1] = (acc1 + cnt // 2) // cnt
                tex[j, 2] = (acc2 + cnt // 2) // cnt
        for i in range(nf):
            filled[front[i]] = 2
        nn = 0
        for i in range(nf):
            j = front[i]
            r, c = j // size, j % size
            for q, ok in ((j - 1, c > 0), (j + 1, c < size - 1), (j - size, r > 0), (j + size, r < size - 1)):
                if ok and filled[q] == 0:
                    filled[q] = 1
                    nxt[nn] = q
                    nn += 1
        front, nxt = nxt, front
        nf = nn


def _check_image(image: Any) -> np.ndarray:
    """The photo as an array: ``(h,w)``, ``(h,w,3)`` or ``(h,w,4)``, uint8, uint16 or float."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)) or 0 in img.shape[:2]:
        raise ImageError(f"extract_texture: image must be (h,w), (h,w,3) or (h,w,4), got {img.shape}")
    if img.dtype not in (np.uint8, np.uint16) and img.dtype.kind != "f":
        raise ImageError(f"extract_texture: unsupported image dtype {img.dtype} (uint8, uint16 or float)")
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        raise ImageError("extract_texture: the image contains NaN or infinite values")
    return img


def _as_float_image(img: np.ndarray) -> np.ndarray:
    """``(h,w,3) float32`` in ``[0, 1]`` of a checked image (``_check_image``)."""
    if img.ndim == 2:
        img = img[:, :, None].repeat(3, axis=2)
    img = img[:, :, :3]
    if img.dtype == np.uint8:
        return img.astype(np.float32) * np.float32(1 / 255)
    if img.dtype == np.uint16:
        return img.astype(np.float32) * np.float32(1 / 65535)
    return np.clip(img, 0, 1).astype(np.float32)


def _pyramid(base: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A box-filtered mip pyramid of ``base (h,w,4) float32`` flattened: data, offsets, widths,
    heights. Level ``l`` pixel ``j`` averages level-0 pixels ``[2^l j, 2^l (j+1))``."""
    out = [base]
    cur = base
    for _ in range(1, levels):
        h, w = cur.shape[:2]
        if h < 2 and w < 2:
            break
        if h % 2 or w % 2:
            cur = np.pad(cur, ((0, h % 2), (0, w % 2), (0, 0)))
        cur = cv2.resize(cur, (cur.shape[1] // 2, cur.shape[0] // 2), interpolation=cv2.INTER_AREA)
        out.append(cur)
    sizes = np.array([a.size for a in out], np.int64)
    offs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    ws = np.array([a.shape[1] for a in out], np.int64)
    hs = np.array([a.shape[0] for a in out], np.int64)
    return np.concatenate([a.ravel() for a in out]), offs, ws, hs


def _mip_levels(uv: np.ndarray, xy: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(m,) float64``: log2 of each triangle's footprint, the larger singular value of its
    texel-to-pixel affine map (0 where a texel covers at most a pixel)."""
    e1u, e2u = uv[F[:, 1]] - uv[F[:, 0]], uv[F[:, 2]] - uv[F[:, 0]]
    e1x, e2x = xy[F[:, 1]] - xy[F[:, 0]], xy[F[:, 2]] - xy[F[:, 0]]
    det = e1u[:, 0] * e2u[:, 1] - e2u[:, 0] * e1u[:, 1]
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    # J = [e1x e2x] @ inv([e1u e2u]); columns of the inverse: (e2u_y, -e1u_y), (-e2u_x, e1u_x) / det
    a = (e1x[:, 0] * e2u[:, 1] - e2x[:, 0] * e1u[:, 1]) * inv
    b = (-e1x[:, 0] * e2u[:, 0] + e2x[:, 0] * e1u[:, 0]) * inv
    c = (e1x[:, 1] * e2u[:, 1] - e2x[:, 1] * e1u[:, 1]) * inv
    d = (-e1x[:, 1] * e2u[:, 0] + e2x[:, 1] * e1u[:, 0]) * inv
    s2 = a * a + b * b + c * c + d * d
    disc = np.sqrt(np.maximum(s2 * s2 - 4.0 * (a * d - b * c) ** 2, 0.0))
    sigma = np.sqrt(0.5 * (s2 + disc))
    return np.log2(np.maximum(sigma, 1.0))


def _check_args(result: Any, size: Any, max_angle: Any, ramp: Any) -> tuple[Any, int, float, float]:
    model = getattr(result, "model", None)
    if model is None or not hasattr(result, "camera") or not hasattr(result, "vertices"):
        raise IglFaceError("extract_texture: result must be a FitResult (a fit's view), got "
                           f"{type(result).__name__}")
    if model.texcoords is None:
        raise ModelError(f"extract_texture: model '{model.name}' has no texture coordinates (no UV layout)")
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 16 <= size <= 16384:
        raise IglFaceError(f"extract_texture: size must be an integer in [16, 16384], got {size!r}")
    try:
        max_angle = float(max_angle)
        ramp = float(ramp)
    except (TypeError, ValueError):
        raise IglFaceError("extract_texture: max_angle and ramp must be numbers (degrees)") from None
    if not 0.0 < max_angle <= 90.0:
        raise IglFaceError(f"extract_texture: max_angle must be in (0, 90] degrees, got {max_angle}")
    if not 0.0 < ramp <= max_angle:
        raise IglFaceError(f"extract_texture: ramp must be in (0, max_angle] degrees, got {ramp}")
    return model, int(size), max_angle, ramp


def extract_texture(
    result: Any,
    image: np.ndarray,
    size: int = 1024,
    max_angle: float = 75.0,
    *,
    ramp: float = 15.0,
    padding: int = 4,
    return_weight: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """The photo's texture on the fitted face, in the model's UV layout.

    Parameters
    ----------
    result : a ``FitResult`` (one view of ``fit`` or ``fit_multi``); its model needs ``texcoords``
    image : (h,w), (h,w,3) or (h,w,4) uint8, uint16 or float in [0, 1], the photo that was fitted
    size : texture width and height in texels
    max_angle : degrees; texels whose surface turns further from the viewer are left out
    ramp : degrees over which alpha falls from 255 to 0 before ``max_angle``
    padding : texels by which colours are extended beyond the covered texels (alpha stays 0
        there), so that a viewer's filtering does not pull black in at chart borders
    return_weight : also return the per-texel blending weight

    Returns
    -------
    texture : (size,size,4) uint8 RGBA, row 0 at ``v = 0`` (the top of the UV layout)
    weight : (size,size) float32, only with ``return_weight``: alpha (in [0, 1]) times the cosine
        of the view angle, 0 where the photo does not see the texel
    """
    model, size, max_angle, ramp = _check_args(result, size, max_angle, ramp)
    img = _check_image(image)
    h, w = img.shape[:2]
    if result.image_size is not None and tuple(result.image_size) != (w, h):
        raise ImageError(f"extract_texture: the image is {w}x{h} but the fit was made on a "
                         f"{result.image_size[0]}x{result.image_size[1]} photo")
    import igl

    V = np.asarray(result.vertices, np.float64)
    F = np.ascontiguousarray(model.faces, np.int64)
    cam = result.camera
    Vi = cam.to_image(V)
    xy = np.ascontiguousarray(Vi[:, :2])
    depth = np.ascontiguousarray(Vi[:, 2])
    nrm = np.ascontiguousarray(igl.per_vertex_normals(V, F), np.float64)
    view = np.ascontiguousarray(cam.view_directions(V), np.float64)
    lay = uv_layout(model, size)
    level = _mip_levels(lay.uv, xy, F)
    n_levels = min(MAX_LEVELS, int(np.ceil(level.max())) + 2)
    margin = 2 ** n_levels
    lo = np.floor(xy.min(0)).astype(int) - margin
    hi = np.ceil(xy.max(0)).astype(int) + margin
    x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
    x1, y1 = min(int(hi[0]), w), min(int(hi[1]), h)
    out = np.zeros((size * size, 4), np.uint8)
    weight = np.zeros(size * size, np.float32)
    if x1 > x0 and y1 > y0:
        crop = Vi - [x0, y0, 0.0]
        r = rasterize(crop, F, (x1 - x0, y1 - y0))
        # pixels on the fitted silhouette mix face and background in a real photo: leave them out
        mask = cv2.erode(r.mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        base = np.zeros((y1 - y0, x1 - x0, 4), np.float32)
        base[:, :, :3] = _as_float_image(img[y0:y1, x0:x1])
        base[~mask] = 0.0
        base[:, :, 3] = mask
        pyr, offs, ws, hs = _pyramid(base, n_levels)
        tol = 0.015 * float(np.ptp(depth)) + 2.0
        cos_max = math.cos(math.radians(max_angle))
        inside = cv2.distanceTransform(r.mask.astype(np.uint8), cv2.DIST_L2, 3).astype(np.float64)
        _texture_kernel(lay.starts, lay.index, lay.bary, F, xy, depth, nrm, view, level,
                        np.ascontiguousarray(r.depth), inside, float(x0), float(y0), pyr, offs, ws, hs,
                        tol, cos_max, 1.0 / (math.cos(math.radians(max_angle - ramp)) - cos_max),
                        out, weight)
    if padding > 0:
        _pad_kernel(out, size, int(padding))
    out = out.reshape(size, size, 4)
    if return_weight:
        return out, weight.reshape(size, size)
    return out


def merge_textures(textures: Sequence[np.ndarray], weights: Sequence[np.ndarray], *,
                   power: float = 4.0, padding: int = 4) -> np.ndarray:
    """Blend the textures of several photos of one face, texel by texel.

    Each texel is the average of the photos' colours weighted by ``weight ** power`` (the
    ``extract_texture`` weights: alpha times the cosine of the view angle), so the photo that sees
    it most frontally dominates and a profile photo fills the cheek a frontal one sees at a grazing
    angle. ``textures`` are ``(s,s,4) uint8``, ``weights`` ``(s,s) float``; returns ``(s,s,4) uint8``
    with alpha the largest of the inputs'.
    """
    if len(textures) == 0 or len(textures) != len(weights):
        raise IglFaceError(f"merge_textures: need as many weights as textures, got {len(textures)} "
                           f"textures and {len(weights)} weights")
    shape = np.asarray(textures[0]).shape
    num = np.zeros((*shape[:2], 3), np.float32)
    den = np.zeros(shape[:2], np.float32)
    alpha = np.zeros(shape[:2], np.uint8)
    for t, wt in zip(textures, weights, strict=True):
        t = np.asarray(t)
        wt = np.asarray(wt, np.float32)
        if t.shape != shape or t.dtype != np.uint8 or wt.shape != shape[:2]:
            raise IglFaceError(f"merge_textures: textures must all be {shape} uint8 with {shape[:2]} weights")
        p = np.power(np.maximum(wt, 0.0), np.float32(power))
        num += t[:, :, :3].astype(np.float32) * p[:, :, None]
        den += p
        alpha = np.maximum(alpha, t[:, :, 3])
    valid = den > 0
    out = np.zeros((*shape[:2], 4), np.uint8)
    rgb = num[valid] / den[valid][:, None]
    out[valid, :3] = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    out[:, :, 3] = np.where(valid, np.maximum(alpha, 1), 0)
    if padding > 0 and shape[0] == shape[1]:
        _pad_kernel(out.reshape(-1, 4), shape[0], int(padding))
    return out


def render_texture(V: np.ndarray, F: np.ndarray, uv: np.ndarray, texture: np.ndarray, camera: Any,
                   size: tuple[int, int], *, background: np.ndarray | None = None,
                   supersample: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Render a textured mesh through ``camera`` with the project's rasteriser.

    Each pixel is the average of ``supersample**2`` samples (antialiased edges); each sample takes
    the bilinearly interpolated texture colour at its surface point's texture coordinates.

    Parameters
    ----------
    V : (n,3) model space, F : (m,3), uv : (n,2) texture coordinates (``v`` down),
    texture : (s,t,3|4) uint8, camera : a fitted camera (``to_image``), size : (w, h) pixels,
    background : (h,w,3) uint8 image behind the face, black if None

    Returns ``image (h,w,3) uint8`` and ``coverage (h,w) float32`` (fraction of samples on the face).
    """
    w, h = int(size[0]), int(size[1])
    ss = int(supersample)
    if ss < 1 or w < 1 or h < 1:
        raise IglFaceError(f"render_texture: size {size} and supersample {supersample} must be positive")
    Vi = camera.to_image(np.asarray(V, np.float64))
    Vi[:, :2] *= ss
    r = rasterize(Vi, F, (w * ss, h * ss))
    from igl_face.image.raster import interpolate

    tex = np.asarray(texture)[:, :, :3].astype(np.float32)
    th, tw = tex.shape[:2]
    uvp = interpolate(r, np.asarray(uv, np.float64), fill=0.0)
    mx = (uvp[:, :, 0] * tw - 0.5).astype(np.float32)
    my = (uvp[:, :, 1] * th - 0.5).astype(np.float32)
    col = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    m = r.mask.astype(np.float32)
    bg = np.zeros((h * ss, w * ss, 3), np.float32) if background is None else cv2.resize(
        np.asarray(background, np.float32), (w * ss, h * ss), interpolation=cv2.INTER_NEAREST)
    img = col * m[:, :, None] + bg * (1.0 - m[:, :, None])
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if ss > 1 else img
    cov = cv2.resize(m, (w, h), interpolation=cv2.INTER_AREA) if ss > 1 else m
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), cov


def texture_coverage(texture: np.ndarray, model: Any) -> float:
    """Fraction of the model's UV-covered texels whose alpha is above zero."""
    t = np.asarray(texture)
    lay = uv_layout(model, t.shape[0])
    return float((t.reshape(-1, t.shape[2])[lay.index, 3] > 0).mean())


__all__ = ["extract_texture", "merge_textures", "render_texture", "texture_coverage", "uv_layout"]
