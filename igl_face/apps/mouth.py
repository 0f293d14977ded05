"""Mouth substitution: the mouth of one photo, carried onto the face of another through two fits.

Both photos are fitted with the same morphable model, so a point of the face is the same triangle
and barycentric coordinates in both fits. The mouth region is defined once on the model
(``mouth_region``), hence it corresponds exactly between the fits. Every target pixel inside the
projected, visible region takes its colour from the source photo at the same surface point; the
seam is removed by Poisson image editing (P. Pérez, M. Gangnet, A. Blake, "Poisson Image Editing",
SIGGRAPH 2003, as OpenCV's ``seamlessClone``). Pixels outside the replaced region are copied
from the target unchanged.

The model's mouth is a hole in the mesh (the SFM's lips bound a slit). So that an open mouth's
inside (teeth, tongue, shadow) corresponds too, the hole is closed by a fan of triangles around a
vertex set slightly behind the lips (``mouth_cap``); these triangles belong to the region.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import cv2
import igl
import numpy as np
import scipy.sparse as sp
from scipy.ndimage import binary_fill_holes
from scipy.sparse.csgraph import dijkstra

from igl_face.apps.photo import _convert_like, colour_layout, fit_model, fit_photo, recombine
from igl_face.errors import IglFaceError, ModelError
from igl_face.fitting.landmarks import MOUTH, OUTER_MOUTH
from igl_face.fitting.model import MorphableModel
from igl_face.image.raster import Raster, interpolate, rasterize

BLENDS = ("poisson", "mixed", "none")


# ---- the region on the model ---------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MouthRegion:
    """The mouth region of a model, shared by every fit of it.

    Attributes
    ----------
    faces : (r,) int64, model faces in the region (all three vertices within ``margin``)
    vertices : (s,) int64, model vertices in the region
    seed : (t,) int64, the mouth itself: mouth landmark vertices, the mouth-hole loop and the
        vertices enclosed by the outer lip outline
    weights : (N,) float64, 1 on the seed, falling smoothly to 0 at geodesic distance ``margin``
    loop : (l,) int64, the boundary loop of the mouth hole (empty if the model has none)
    margin : geodesic margin around the seed, in model units
    """

    faces: np.ndarray
    vertices: np.ndarray
    seed: np.ndarray
    weights: np.ndarray
    loop: np.ndarray
    margin: float
    cap_depth: float = field(default=0.0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": "mouth",
            "definition": "model vertices within geodesic distance `margin` (on the mean shape) of "
                          "the mouth: ibug 49-68 landmark vertices, the mouth-hole loop and the "
                          "vertices inside the outer lip outline; faces with all three vertices in it, "
                          "plus a cap closing the mouth hole",
            "margin": self.margin,
            "n_faces": int(self.faces.size),
            "n_vertices": int(self.vertices.size),
            "vertices": self.vertices.tolist(),
        }


def _mouth_loop(model: MorphableModel) -> np.ndarray:
    lm = model.landmark_vertices[MOUTH]
    lm = lm[lm >= 0]
    best, hits = np.zeros(0, np.int64), 1
    for loop in igl.boundary_loop_all(np.asarray(model.faces)):
        n = int(np.isin(lm, loop).sum())
        if n > hits:
            best, hits = np.asarray(loop, np.int64), n
    return best


@functools.lru_cache(maxsize=8)
def mouth_region(model: MorphableModel, margin: float = 0.2) -> MouthRegion:
    """The mouth region of ``model``, grown around the mouth by a geodesic margin.

    ``margin`` is a fraction of the mean shape's mouth width (ibug 49 to ibug 55); distances are
    shortest paths along mesh edges of the mean shape (Dijkstra), a close stand-in for geodesic
    distance on a mesh this regular. Raises ``ModelError`` if the model has no vertices for the
    outer lip landmarks.
    """
    lmv = model.landmark_vertices
    outer = lmv[OUTER_MOUTH]
    if (outer < 0).any():
        raise ModelError(f"model '{model.name}': the outer lip landmarks (ibug 49-60) need vertices")
    V, F = np.asarray(model.mean), np.asarray(model.faces)
    width = float(np.linalg.norm(V[lmv[48]] - V[lmv[54]]))
    near = V[:, 2] >= V[outer, 2].min() - 0.5 * width
    inside = np.flatnonzero(_in_polygon(V[:, :2], V[outer, :2]) & near)
    mouth = lmv[MOUTH]
    loop = _mouth_loop(model)
    seed = np.unique(np.concatenate([mouth[mouth >= 0], loop, inside]))
    E = np.asarray(igl.edges(F))
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    n = len(V)
    G = sp.coo_matrix((length, (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    dist = dijkstra(G, directed=False, indices=seed, min_only=True)
    reach = margin * width
    in_region = dist <= reach
    faces = np.flatnonzero(in_region[F].all(axis=1))
    t = np.clip(1.0 - dist / reach, 0.0, 1.0)
    weights = t * t * (3.0 - 2.0 * t)
    out = MouthRegion(faces, np.flatnonzero(in_region), seed, weights, loop, float(reach),
                      cap_depth=0.1 * width)
    for a in (out.faces, out.vertices, out.seed, out.weights, out.loop):
        a.setflags(write=False)
    return out


def _in_polygon(P: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``(k,) bool``: points ``P (k,2)`` inside the closed polygon ``poly (l,2)`` (even-odd rule)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = P[:, 0:1], P[:, 1:2]
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (crosses & (x < xi)).sum(axis=1) % 2 == 1


def mouth_cap(V: np.ndarray, F: np.ndarray, region: MouthRegion) -> tuple[np.ndarray, np.ndarray]:
    """Close the mouth hole of a shape: ``V (N,3)``, ``F (M,3)`` -> ``(N+1,3)``, ``(M+l,3)``.

    The new vertex sits at the centroid of the hole's loop, ``region.cap_depth`` behind it (model
    ``-z``); the new faces are a fan from it to the loop edges, face ids ``M .. M+l-1``.
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    loop = region.loop
    if loop.size < 3:
        return V, F
    c = V[loop].mean(axis=0) - np.array([0.0, 0.0, region.cap_depth])
    k = len(V)
    fan = np.column_stack([loop, np.roll(loop, -1), np.full(loop.size, k)])
    return np.vstack([V, c]), np.vstack([F, fan])


def region_faces(region: MouthRegion, n_faces: int) -> np.ndarray:
    """``(r + l,)`` face ids of the region in a mesh capped by ``mouth_cap`` (``n_faces`` model faces)."""
    n_cap = region.loop.size if region.loop.size >= 3 else 0
    return np.concatenate([region.faces, n_faces + np.arange(n_cap)])


# ---- the swap ------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MouthResult:
    """The result of ``swap_mouth``.

    Attributes
    ----------
    image : the target photo with the source's mouth, same size, layout and depth as the target
    mask : (h,w) bool, the pixels that were replaced (nothing else differs from the target)
    transferred : the source's texture mapped onto the target before blending (target layout)
    info : JSON-ready description of the replaced region
    source_fit, target_fit : the two fits
    target_vertices : (N,3) float64, the target geometry used (with the carried expression)
    """

    image: np.ndarray
    mask: np.ndarray
    transferred: np.ndarray
    info: dict[str, Any]
    source_fit: Any
    target_fit: Any
    target_vertices: np.ndarray


def carried_expression(target_fit: Any, source_fit: Any, region: MouthRegion) -> np.ndarray:
    """Target vertices ``(N,3)`` whose mouth takes the source's expression.

    The target's identity with the source's expression coefficients gives the displacement of
    each vertex; it is applied with ``region.weights`` (1 on the mouth, 0 from the region's border
    on), so the target moves only inside the region and the region's outline stays where the
    target photo has it: an open source mouth opens the target's lips, and the pixels around the
    region are untouched. A large change of expression can fold the region's inside over its
    outline; ``swap_mouth`` therefore replaces only pixels inside the region's projection under
    both the fitted and the carried geometry.
    """
    model = fit_model(target_fit)
    ident = np.asarray(target_fit.identity)
    delta = model.shape(ident, np.asarray(source_fit.expression)) - model.shape(
        ident, np.asarray(target_fit.expression))
    return np.asarray(target_fit.vertices, np.float64) + region.weights[:, None] * delta


def swap_mouth(
    source_img: np.ndarray,
    source_lm: np.ndarray,
    target_img: np.ndarray,
    target_lm: np.ndarray,
    *,
    model: MorphableModel | None = None,
    carry_expression: bool = True,
    blend: str = "poisson",
    margin: float = 0.2,
    depth_tolerance: float = 2.0,
    erode: int = 1,
    source_fit: Any = None,
    target_fit: Any = None,
    fit_params: dict[str, Any] | None = None,
) -> MouthResult:
    """Replace the mouth of ``target_img`` by the mouth of ``source_img``.

    Parameters
    ----------
    source_img, target_img : (h,w), (h,w,3) or (h,w,4) uint8/uint16 images (grey, RGB, RGBA)
    source_lm, target_lm : (68,2) float64 ibug landmarks in pixels (NaN: missing)
    model : the morphable model (default ``load_model("sfm")``)
    carry_expression : give the target's mouth the source's expression first (``carried_expression``)
    blend : "poisson" (seamlessClone, normal), "mixed" (mixed gradients) or "none" (paste)
    margin : the region's margin around the mouth, a fraction of the mouth width (``mouth_region``)
    depth_tolerance : model units; a source point is visible when no surface of the source fit is
        nearer than this in front of it
    erode : pixels removed from the region's rim before blending (rasterisation leaves the rim ragged)
    source_fit, target_fit : fits already made (``igl_face.fit`` results), to skip fitting
    fit_params : keyword arguments for ``igl_face.fit``

    Target pixels whose source point is hidden in the source photo (depth test) or falls outside it
    are left out of the mask and keep the target's colours, except where they are enclosed by
    visible ones (and one-pixel gaps, rasterisation noise at folds): those take what the source
    photo shows at that position, the occluding surface. That happens when an open target mouth
    meets a closed source mouth without ``carry_expression``: the target's mouth opening becomes
    the source's closed lips rather than a hole of the target's own teeth. The Poisson blend then
    removes the seam.
    """
    if blend not in BLENDS:
        raise IglFaceError(f"blend must be one of {', '.join(BLENDS)}, got {blend!r}")
    fp = fit_params or {}
    if source_fit is None:
        source_fit = fit_photo(source_img, source_lm, model, "source landmarks", **fp)
    if target_fit is None:
        target_fit = fit_photo(target_img, target_lm, model, "target landmarks", **fp)
    model = fit_model(target_fit)
    region = mouth_region(model, float(margin))
    F = np.asarray(model.faces)
    Vt = carried_expression(target_fit, source_fit, region) if carry_expression else np.asarray(
        target_fit.vertices, np.float64)
    t_col, t_alpha = colour_layout(target_img, "target image")
    s_col, _ = colour_layout(source_img, "source image")
    th, tw = t_col.shape[:2]
    sh, sw = s_col.shape[:2]

    Vtc, Fc = mouth_cap(Vt, F, region)
    Vsc, _ = mouth_cap(np.asarray(source_fit.vertices, np.float64), F, region)
    rt = rasterize(target_fit.camera.to_image(Vtc), Fc, (tw, th))
    Vs_img = source_fit.camera.to_image(Vsc)
    rs = rasterize(Vs_img, Fc, (sw, sh))
    rfaces = region_faces(region, len(F))
    in_region = np.isin(rt.face_id, rfaces)
    if carry_expression:
        V0c, _ = mouth_cap(np.asarray(target_fit.vertices, np.float64), F, region)
        r0 = rasterize(target_fit.camera.to_image(V0c), Fc, (tw, th))
        in_region &= np.isin(r0.face_id, rfaces)
    pos = interpolate(rt, Vs_img)  # (th,tw,3): source x, y, depth of each target pixel's surface point
    inside = in_region & (pos[..., 0] >= 0) & (pos[..., 0] < sw) & (pos[..., 1] >= 0) & (pos[..., 1] < sh)
    visible = inside.copy()
    visible[inside] = _visible(rs, pos[inside], depth_tolerance * source_fit.camera.depth_scale)
    k3 = np.ones((3, 3), np.uint8)
    closed = visible | ((cv2.morphologyEx(visible.astype(np.uint8), cv2.MORPH_CLOSE, k3) > 0) & inside)
    mask = binary_fill_holes(closed) & inside
    filled = mask & ~visible
    if erode > 0:
        k = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
        mask = cv2.erode(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0

    src = _convert_like(s_col, t_col)
    mapx = np.where(mask, pos[..., 0] - 0.5, -1).astype(np.float32)
    mapy = np.where(mask, pos[..., 1] - 0.5, -1).astype(np.float32)
    warped = cv2.remap(src, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    hi = 65535.0 if t_col.dtype == np.uint16 else 255.0
    warped = np.clip(np.rint(warped), 0, hi).astype(t_col.dtype)
    transferred = t_col.copy()
    transferred[mask] = warped[mask]
    out = t_col.copy()
    if mask.any():
        blended = transferred if blend == "none" else _poisson(transferred, t_col, mask, blend)
        out[mask] = blended[mask]

    ys, xs = np.nonzero(mask)
    info = {
        "region": region.to_dict(),
        "pixels": int(mask.sum()),
        "bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1] if xs.size else None,
        "outline": _outline(mask),
        "excluded_pixels": {
            "outside_source_image": int((in_region & ~inside).sum()),
            "hidden_in_source": int((inside & ~visible & ~filled).sum()),
            "eroded_rim": int((in_region & ~mask).sum()) - int((in_region & ~visible & ~filled).sum()),
        },
        "hidden_in_source_filled": int(filled.sum()),
        "carry_expression": bool(carry_expression),
        "blend": blend,
        "source_expression": dict(zip(model.expression_names, np.asarray(source_fit.expression).tolist(),
                                      strict=False)),
        "target_expression": dict(zip(model.expression_names, np.asarray(target_fit.expression).tolist(),
                                      strict=False)),
    }
    return MouthResult(
        image=recombine(out, t_alpha, np.asarray(target_img)),
        mask=mask,
        transferred=recombine(transferred, t_alpha, np.asarray(target_img)),
        info=info,
        source_fit=source_fit,
        target_fit=target_fit,
        target_vertices=Vt,
    )



def _visible(rs: Raster, pos: np.ndarray, tol: float) -> np.ndarray:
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


def _poisson(composite: np.ndarray, dst: np.ndarray, mask: np.ndarray, blend: str) -> np.ndarray:
    """Poisson-blend ``composite`` into ``dst`` over ``mask`` with seamlessClone.

    seamlessClone takes 8-bit, 3-channel images: grey is blended as three equal channels; a 16-bit
    image is blended in 8 bits and only the smooth correction the blend adds is applied at 16 bits.
    """
    flag = cv2.NORMAL_CLONE if blend == "poisson" else cv2.MIXED_CLONE
    grey = composite.ndim == 2
    c3 = np.repeat(composite[:, :, None], 3, axis=2) if grey else composite
    d3 = np.repeat(dst[:, :, None], 3, axis=2) if grey else dst
    if composite.dtype == np.uint16:
        c8 = (c3.astype(np.float32) / 257.0).round().astype(np.uint8)
        d8 = (d3.astype(np.float32) / 257.0).round().astype(np.uint8)
    else:
        c8, d8 = np.ascontiguousarray(c3), np.ascontiguousarray(d3)
    m8 = mask.astype(np.uint8) * 255
    x, y, w, h = cv2.boundingRect(m8)
    if w < 3 or h < 3:
        return composite
    centre = (x + w // 2, y + h // 2)
    # seamlessClone works in BGR order; channels are blended independently, so RGB passes through.
    res = cv2.seamlessClone(c8, d8, m8, centre, flag)
    if composite.dtype == np.uint16:
        corr = (res.astype(np.float32) - c8.astype(np.float32)) * 257.0
        res = np.clip(c3.astype(np.float32) + corr, 0, 65535).round().astype(np.uint16)
    return res[:, :, 0] if grey else res


def _outline(mask: np.ndarray) -> list[list[list[int]]]:
    """The replaced region's outer contours as pixel polygons ``[[x, y], ...]``."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c.reshape(-1, 2).tolist() for c in contours]
