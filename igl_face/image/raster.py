"""Rasterising a projected triangle mesh: which triangle, at which barycentric coordinates, covers
each pixel, with a depth test.

One rasteriser serves the fitting overlay, mouth substitution and photo editing. Vertices come in
image space (``Camera.to_image``): pixel x, pixel y, depth with larger nearer the viewer. Pixels are
sampled at their centres ``(c + 0.5, r + 0.5)`` (the convention of ``igl_face.fitting.camera``); a pixel is
covered by a triangle when its centre lies inside or on the triangle's boundary, and the nearest
covering triangle wins (ties go to the lower face index, so the result is deterministic). With an
orthographic or weak-perspective camera depth is affine in the image, so interpolating it with the
screen-space barycentrics is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from igl_face.errors import IglFaceError, MeshError


@dataclass(frozen=True, eq=False)
class Raster:
    """The result of ``rasterize``.

    Attributes
    ----------
    face_id : (h,w) int64, the visible triangle at each pixel, -1 for background
    bary : (h,w,3) float64, barycentric coordinates of the pixel centre in that triangle (0 off it)
    depth : (h,w) float64, interpolated depth (larger nearer), -inf for background
    V : (n,3) float64, the image-space vertices that were rasterised
    F : (m,3) int64, the triangles
    """

    face_id: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    V: np.ndarray
    F: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return int(self.face_id.shape[1]), int(self.face_id.shape[0])

    @property
    def mask(self) -> np.ndarray:
        """``(h,w) bool``: pixels covered by the mesh."""
        return self.face_id >= 0


@numba.njit(cache=True)
def _raster_kernel(V: np.ndarray, F: np.ndarray, w: int, h: int, cull: bool,
                   fid: np.ndarray, bary: np.ndarray, zbuf: np.ndarray) -> None:  # pragma: no cover
    for f in range(F.shape[0]):
        i0, i1, i2 = F[f, 0], F[f, 1], F[f, 2]
        x0, y0, z0 = V[i0, 0], V[i0, 1], V[i0, 2]
        x1, y1, z1 = V[i1, 0], V[i1, 1], V[i1, 2]
        x2, y2, z2 = V[i2, 0], V[i2, 1], V[i2, 2]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not np.isfinite(area):
            continue
        if cull and area > 0.0:
            continue
        xmin = max(int(np.floor(min(x0, min(x1, x2)) - 0.5)), 0)
        xmax = min(int(np.ceil(max(x0, max(x1, x2)) - 0.5)), w - 1)
        ymin = max(int(np.floor(min(y0, min(y1, y2)) - 0.5)), 0)
        ymax = min(int(np.ceil(max(y0, max(y1, y2)) - 0.5)), h - 1)
        inv = 1.0 / area
        for r in range(ymin, ymax + 1):
            py = r + 0.5
            for c in range(xmin, xmax + 1):
                px = c + 0.5
                b0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) * inv
                b1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) * inv
                b2 = ((x0 - px) * (y1 - py) - (x1 - px) * (y0 - py)) * inv
                if b0 < 0.0 or b1 < 0.0 or b2 < 0.0:
                    continue
                z = b0 * z0 + b1 * z1 + b2 * z2
                if z > zbuf[r, c]:
                    zbuf[r, c] = z
                    fid[r, c] = f
                    bary[r, c, 0] = b0
                    bary[r, c, 1] = b1
                    bary[r, c, 2] = b2


def _check_inputs(V_img: object, F: object) -> tuple[np.ndarray, np.ndarray]:
    V = np.ascontiguousarray(np.asarray(V_img, dtype=np.float64))
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"rasterize: image-space vertices must be (n,3) (x, y, depth), got {V.shape}")
    Fa = np.asarray(F)
    if Fa.ndim != 2 or Fa.shape[1] != 3 or not np.issubdtype(Fa.dtype, np.integer):
        raise MeshError(f"rasterize: faces must be an (m,3) integer array, got {Fa.shape} {Fa.dtype}")
    Fa = np.ascontiguousarray(Fa, dtype=np.int64)
    if Fa.size and (Fa.min() < 0 or Fa.max() >= len(V)):
        raise MeshError(f"rasterize: face indices must lie in [0, {len(V)})")
    return V, Fa


def rasterize(V_img: np.ndarray, F: np.ndarray, size: tuple[int, int], *,
              cull_backfaces: bool = False) -> Raster:
    """Rasterise a projected mesh with a depth test (z-buffer).

    Parameters
    ----------
    V_img : (n,3) float64, pixel x, pixel y, depth (larger nearer), e.g. ``camera.to_image(V)``
    F : (m,3) int64
    size : (width, height) of the image in pixels
    cull_backfaces : skip triangles facing away from the viewer: those that appear clockwise on
        screen (positive signed area in image coordinates, y down), for an outward-oriented mesh

    Returns
    -------
    Raster with ``face_id (h,w) int64``, ``bary (h,w,3) float64``, ``depth (h,w) float64``.
    """
    V, Fa = _check_inputs(V_img, F)
    w, h = int(size[0]), int(size[1])
    if w <= 0 or h <= 0:
        raise IglFaceError(f"rasterize: image size must be positive, got {size}")
    fid = np.full((h, w), -1, np.int64)
    bary = np.zeros((h, w, 3), np.float64)
    zbuf = np.full((h, w), -np.inf, np.float64)
    if Fa.size:
        _raster_kernel(V, Fa, w, h, bool(cull_backfaces), fid, bary, zbuf)
    for a in (fid, bary, zbuf, V, Fa):
        a.setflags(write=False)
    return Raster(fid, bary, zbuf, V, Fa)


def visible_faces(raster: Raster) -> np.ndarray:
    """``(m,) bool``: the triangles that cover at least one pixel centre after the depth test."""
    vis = np.zeros(len(raster.F), bool)
    ids = raster.face_id[raster.face_id >= 0]
    vis[ids] = True
    return vis


def interpolate(raster: Raster, values: np.ndarray, fill: float = np.nan) -> np.ndarray:
    """Per-pixel barycentric interpolation of per-vertex ``values (n,d)`` -> ``(h,w,d)`` float64.

    Background pixels get ``fill``. Passing another image-space embedding of the same mesh (for
    example the rest positions of a deformed mesh) maps each pixel to the same surface point there.
    """
    vals = np.asarray(values, np.float64)
    if vals.ndim == 1:
        vals = vals[:, None]
    if vals.shape[0] != len(raster.V):
        raise IglFaceError(f"interpolate: values must have {len(raster.V)} rows, got {vals.shape[0]}")
    h, w = raster.face_id.shape
    out = np.full((h, w, vals.shape[1]), fill, np.float64)
    m = raster.face_id >= 0
    tri = raster.F[raster.face_id[m]]
    out[m] = np.einsum("kj,kjd->kd", raster.bary[m], vals[tri])
    return out


def lookup(raster: Raster, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The visible surface point under each image position ``xy (k,2)`` (pixels, not pixel centres).

    Returns ``face_ids (k,) int64`` (-1 where no triangle covers the point) and ``bary (k,3)``
    float64: exact barycentric coordinates of the position itself in the nearest triangle that
    contains it, so that ``sum_j bary[:, j] * V_img[F[face, j], :2] == xy``. Positions outside the
    image are looked up the same way (the mesh may extend beyond it).
    """
    P = np.asarray(xy, np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise IglFaceError(f"lookup: positions must be (k,2), got {P.shape}")
    V, F = raster.V, raster.F
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = (B[:, 0] - A[:, 0]) * (C[:, 1] - A[:, 1]) - (C[:, 0] - A[:, 0]) * (B[:, 1] - A[:, 1])
    ok = area != 0
    safe = np.where(ok, area, 1.0)
    fids = np.full(len(P), -1, np.int64)
    bary = np.zeros((len(P), 3))
    for i, (px, py) in enumerate(P):
        b0 = ((B[:, 0] - px) * (C[:, 1] - py) - (C[:, 0] - px) * (B[:, 1] - py)) / safe
        b1 = ((C[:, 0] - px) * (A[:, 1] - py) - (A[:, 0] - px) * (C[:, 1] - py)) / safe
        b2 = 1.0 - b0 - b1
        tol = -1e-12
        inside = ok & (b0 >= tol) & (b1 >= tol) & (b2 >= tol)
        if not inside.any():
            continue
        cand = np.flatnonzero(inside)
        z = b0[cand] * A[cand, 2] + b1[cand] * B[cand, 2] + b2[cand] * C[cand, 2]
        best = cand[np.argmax(z)]
        b = np.clip([b0[best], b1[best], b2[best]], 0.0, None)
        fids[i] = best
        bary[i] = b / b.sum()
    return fids, bary
