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
from scipy.sparse.csgraph import dijkstra

from igl_face.apps.correspondence import correspondence, is_grey, low_pass, source_scale
from igl_face.apps.inner_mouth import plan_inner_mouth, refill
from igl_face.apps.photo import colour_layout, fit_model, fit_photo, recombine
from igl_face.errors import IglFaceError, ModelError
from igl_face.fitting.landmarks import MOUTH, OUTER_MOUTH
from igl_face.fitting.model import MorphableModel
from igl_face.image import blend as blend_mod
from igl_face.image.raster import rasterize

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
    alpha : (h,w) float32, the weight of the blended pixels over the target's (0 outside ``mask``,
        rising to 1 over the feather width inside the outline)
    transferred : the source's texture mapped onto the target, colour-matched, before blending
        (target layout); inside the mask, where the target keeps its inner mouth, the target's
    info : JSON-ready description of the replaced region
    source_fit, target_fit : the two fits
    target_vertices : (N,3) float64, the target geometry used (with the carried expression)
    """

    image: np.ndarray
    mask: np.ndarray
    alpha: np.ndarray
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
    erode: float = 0.5,
    feather: float = 0.08,
    match_colour: bool = True,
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
    blend : "poisson" (Poisson image editing), "mixed" (mixed gradients) or "none" (paste); both
        blends are solved in a bounded domain and cannot clip (``igl_face.image.blend``)
    margin : the region's margin around the mouth, a fraction of the mouth width (``mouth_region``)
    depth_tolerance : model units; a source point is visible when no surface of the source fit is
        nearer than this in front of it
    erode : pixels taken off the region's outline (sub-pixel); the outline's last pixels sample the
        source where the fits agree least
    feather : width of the fade from the target into the carried pixels at the outline, a fraction
        of the target's mouth width (at least 1.5 pixels)
    match_colour : give the carried pixels the target's Lab lightness and chroma statistics over the
        region's outer band (``igl_face.image.blend.match_colour``); a grey target stays grey
    source_fit, target_fit : fits already made (``igl_face.fit`` results), to skip fitting
    fit_params : keyword arguments for ``igl_face.fit``

    Target pixels whose source point is hidden in the source photo (depth test) or falls outside it
    are left out of the mask and keep the target's colours, except where they are enclosed by
    visible ones (and one-pixel gaps, rasterisation noise at folds): those take what the source
    photo shows at that position, the occluding surface. The inner mouth (the lip opening, closed
    by ``mouth_cap``) is a part of its own (``igl_face.apps.inner_mouth``): it shows the source's
    inside when both mouths are open; when only one of them is (an open source into a closed target
    without ``carry_expression``, or the reverse), the target keeps its own teeth, or the source's
    lips close over the target's own lip line, so no sliver of the other photo's inside shows.

    When the source's mouth has fewer pixels than the target's, it is upsampled bilinearly (no
    ringing) and ``info["resampling"]`` says by which factor; when it has more, it is low-passed
    before it is sampled (no aliasing).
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
    Vt = carried_expression(target_fit, source_fit, region) if carry_expression else np.asarray(
        target_fit.vertices, np.float64)
    t_col, t_alpha = colour_layout(target_img, "target image")
    s_col, _ = colour_layout(source_img, "source image")
    # 1. where each target pixel of the region comes from in the source photo
    cor = _correspond(source_fit, target_fit, Vt, region, carry_expression, s_col.shape[:2],
                      t_col.shape[:2], depth_tolerance)
    mask = cor.distance > erode
    mouth_px = _mouth_width(target_fit, Vt)
    alpha_width = max(1.5, feather * mouth_px)
    alpha = blend_mod.feather(cor.distance - erode, alpha_width)
    s_px = source_scale(cor.pos, mask)
    inner = plan_inner_mouth(np.asarray(target_lm, np.float64), np.asarray(source_lm, np.float64), s_px,
                             cor.inner, mask, carry_expression, mouth_px)
    # 2. the carried pixels, toned like the target, blended in
    out, transferred, match, grey = _composite(s_col, t_col, cor, mask, alpha, inner, s_px, blend,
                                               match_colour)
    # 3. what was done
    info = _describe(region, mask, cor, inner, s_px, match, grey, blend, carry_expression, alpha_width,
                     model, source_fit, target_fit)
    return MouthResult(
        image=recombine(out, t_alpha, np.asarray(target_img)),
        mask=mask,
        alpha=np.where(mask, alpha, 0.0).astype(np.float32),
        transferred=recombine(transferred, t_alpha, np.asarray(target_img)),
        info=info,
        source_fit=source_fit,
        target_fit=target_fit,
        target_vertices=Vt,
    )


def _correspond(source_fit: Any, target_fit: Any, Vt: np.ndarray, region: MouthRegion, carry: bool,
                source_hw: tuple[int, ...], target_hw: tuple[int, ...], depth_tolerance: float) -> Any:
    """The pixel correspondence of the region (``correspondence``), the mouth holes capped."""
    model = fit_model(target_fit)
    F = np.asarray(model.faces)
    (sh, sw), (th, tw) = source_hw, target_hw
    Vtc, Fc = mouth_cap(Vt, F, region)
    Vsc, _ = mouth_cap(np.asarray(source_fit.vertices, np.float64), F, region)
    Vs_img = source_fit.camera.to_image(Vsc)
    rs = rasterize(Vs_img, Fc, (sw, sh))
    rfaces = region_faces(region, len(F))
    r0_img = None
    if carry:
        V0c, _ = mouth_cap(np.asarray(target_fit.vertices, np.float64), F, region)
        r0_img = target_fit.camera.to_image(V0c)
    return correspondence(target_fit.camera.to_image(Vtc), r0_img, Fc, rs, Vs_img, rfaces, len(F),
                          (tw, th), depth_tolerance * source_fit.camera.depth_scale)


def _composite(s_col: np.ndarray, t_col: np.ndarray, cor: Any, mask: np.ndarray, alpha: np.ndarray,
               inner: Any, s_px: float, blend: str, match_colour: bool,
               ) -> tuple[np.ndarray, np.ndarray, Any, bool]:
    """The target with the carried pixels (toned to the target in Lab, then blended) in ``mask``;
    the carried pixels alone (``transferred``); the colour match; whether the target is grey."""
    hi = 65535.0 if t_col.dtype == np.uint16 else 255.0
    grey = is_grey(t_col)
    t3 = t_col.astype(np.float32)
    t3 = np.repeat(t3[:, :, None], 3, axis=2) if t3.ndim == 2 else t3
    warped = _carried_pixels(s_col, cor.pos, mask, s_px, hi)
    warped = refill(warped, inner.refill, mask)
    band = mask & ~inner.keep & ~cor.inner & (cor.distance <= max(3.0, 0.35 * float(cor.distance.max())))
    match = None
    if match_colour and mask.any():
        warped, match = blend_mod.match_colour(warped, t3, band, hi, grey=grey)
    elif grey:
        warped[...] = cv2.cvtColor(warped, cv2.COLOR_RGB2GRAY)[..., None]
    warped[inner.keep] = t3[inner.keep]
    res, trans = _blend(warped, t3, mask, alpha, inner.keep, hi, blend, grey)
    if t_col.ndim == 2 or not grey:
        res, trans = res.astype(t_col.dtype), trans.astype(t_col.dtype)
    else:
        res = np.repeat(res[:, :, None], 3, axis=2).astype(t_col.dtype)
        trans = np.repeat(trans[:, :, None], 3, axis=2).astype(t_col.dtype)
    out, transferred = t_col.copy(), t_col.copy()
    out[mask] = res[mask]
    transferred[mask] = trans[mask]
    return out, transferred, match, grey


def _describe(region: MouthRegion, mask: np.ndarray, cor: Any, inner: Any, s_px: float, match: Any,
              grey: bool, blend: str, carry: bool, alpha_width: float, model: MorphableModel,
              source_fit: Any, target_fit: Any) -> dict[str, Any]:
    """The side JSON of a swap: the region, the pixels replaced and left out, and how."""
    ys, xs = np.nonzero(mask)
    factor = 1.0 / s_px if s_px > 0 else 1.0
    names = model.expression_names
    return {
        "region": region.to_dict(),
        "pixels": int(mask.sum()),
        "bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1] if xs.size else None,
        "outline": _outline(mask),
        "excluded_pixels": {
            "outside_source_image": int((cor.in_region & ~cor.inside).sum()),
            "hidden_in_source": int((cor.inside & ~cor.visible & ~cor.mask).sum()),
            "eroded_rim": int((cor.mask & ~mask).sum()),
        },
        "hidden_in_source_filled": int((mask & ~cor.visible).sum()),
        "carry_expression": bool(carry),
        "blend": blend,
        "feather_px": round(float(alpha_width), 3),
        "colour_match": match.to_dict() if match is not None else None,
        "grey_target": grey,
        "resampling": {"source_pixels_per_target_pixel": round(s_px, 4), "factor": round(factor, 4),
                       "kind": "upsampled (bilinear)" if factor > 1.25 else
                               "low-passed and downsampled" if s_px > 1.25 else "about 1:1"},
        "inner_mouth": {**inner.to_dict(), "cap_pixels": int((cor.inner & mask).sum())},
        "source_expression": dict(zip(names, np.asarray(source_fit.expression).tolist(), strict=False)),
        "target_expression": dict(zip(names, np.asarray(target_fit.expression).tolist(), strict=False)),
    }


def _carried_pixels(s_col: np.ndarray, pos: np.ndarray, mask: np.ndarray, s_px: float,
                    hi: float) -> np.ndarray:
    """``(h,w,3) float32``: the source photo sampled at each target pixel's source position (in the
    target's value range ``0..hi``), low-passed first when the source is the larger (``low_pass``),
    bilinear (no ringing, no overshoot) when it is the smaller."""
    src = low_pass(s_col, pos, mask, s_px) if mask.any() and s_px > 1.25 else s_col
    s_top = 65535.0 if s_col.dtype == np.uint16 else 255.0
    s3 = src.astype(np.float32) * np.float32(hi / s_top)
    s3 = np.repeat(s3[:, :, None], 3, axis=2) if s3.ndim == 2 else s3
    mapx = np.where(mask, pos[..., 0] - 0.5, -1).astype(np.float32)
    mapy = np.where(mask, pos[..., 1] - 0.5, -1).astype(np.float32)
    return cv2.remap(s3, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _blend(warped: np.ndarray, t3: np.ndarray, mask: np.ndarray, alpha: np.ndarray, keep: np.ndarray,
           hi: float, blend: str, grey: bool) -> tuple[np.ndarray, np.ndarray]:
    """Blend the carried pixels into the target over ``mask`` and fade them in by ``alpha``.

    Works on one plane for a grey target, three otherwise; returns the result and the carried
    pixels, rounded, in that layout (float arrays of integral values in ``0..hi``).
    """
    work_s = warped[..., 0] if grey else warped
    work_t = t3[..., 0] if grey else t3
    if blend == "none" or not mask.any():
        blended = work_s.astype(np.float64)
    else:
        blended = blend_mod.poisson_blend(work_s, work_t, mask, hi, mixed=blend == "mixed", keep=keep,
                                          weight=alpha)
    a = alpha if work_t.ndim == 2 else alpha[..., None]
    m = mask if work_t.ndim == 2 else mask[..., None]
    comp = np.where(m, work_t + a * (blended - work_t), work_t)
    return np.clip(np.rint(comp), 0, hi), np.clip(np.rint(work_s), 0, hi)


def _mouth_width(fit: Any, V: np.ndarray) -> float:
    """The mouth's width in the photo, pixels: the projected model points of ibug 49 and 55."""
    lmv = fit_model(fit).landmark_vertices
    p = fit.camera.project(np.asarray(V, np.float64)[lmv[[48, 54]]])
    return float(np.linalg.norm(p[0] - p[1]))


def _outline(mask: np.ndarray) -> list[list[list[int]]]:
    """The replaced region's outer contours as pixel polygons ``[[x, y], ...]``."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c.reshape(-1, 2).tolist() for c in contours]
