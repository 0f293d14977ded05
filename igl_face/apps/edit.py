"""Face photo editing: drag points of a photographed face, deform the fitted 3D face, warp the photo.

The model is fitted to the photo's landmarks. Each drag starts at a pixel on the face: the visible
surface point under it (the exact point, by ``raster.lookup``) becomes a surface-point handle, and
its target is the point at the same depth whose projection is the drag's end. The fitted mesh is
deformed with a registered deformer plugin, and the photo follows the motion of the projected mesh:
every pixel covered by the deformed, projected, visible mesh takes its colour from the same surface
point (triangle and barycentric coordinates) on the rest projection, a piecewise affine warp. Off
the face the backward displacement of the face's edge is extended smoothly (multi-scale normalised
convolution) and faded to zero with the distance to the face, so nothing tears at the outline and
pixels far from the face are copied unchanged. For the warp the model's mouth hole is closed
(``igl_face.apps.mouth.mouth_cap``), so the inside of the mouth moves with the lips.

Anchors keep parts still: ``anchors`` are pixels whose surface points keep their rest positions.
Methods that do not need the model (ARAP, Laplacian, biharmonic, ...) also fix, by default, every
vertex farther than ``anchor_radius`` (a fraction of the model's outer-eye-corner distance) from
all drag points: they need fixed handles to be well posed, and it keeps the edit local. Face IK
(``needs_model``) keeps the face a plausible face through the model's prior; in this app its prior
is centred on the fit (``relative=True``), the handle noise is small (``sigma=0.05``) and the far
vertices are weak soft handles (``anchor_weight``), so that the drags are met to under a pixel
while the rest of the face moves little (without them the minimum-norm change of the coefficients
moves the whole face more than the drag itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from igl_face.apps.mouth import mouth_cap, mouth_region
from igl_face.apps.photo import colour_layout, fit_model, fit_photo
from igl_face.deform.handles import Handles
from igl_face.errors import DeformError, HandleError, ModelError
from igl_face.fitting.landmarks import LEFT_EYE_OUTER, RIGHT_EYE_OUTER
from igl_face.fitting.model import MorphableModel
from igl_face.image.raster import interpolate, lookup, rasterize
from igl_face.registry import registry

EDIT_DEFAULTS: dict[str, dict[str, Any]] = {"face-ik": {"sigma": 0.05}}
"""Deformer parameters photo editing uses unless the caller sets them: Face IK follows a drag to
0.05 mm (its plugin default, 1 mm, suits drags on a mesh; a photo drag is one exact pixel). Shown in
``igl-face edit --help`` and recorded in every ``EditResult.params``."""


@dataclass(frozen=True, eq=False)
class EditResult:
    """The result of ``edit_photo``.

    Attributes
    ----------
    image : the edited photo, same size, layout and depth as the input
    fit : the fit of the model to the photo
    vertices : (N,3) float64, the deformed fitted shape (model space)
    handles : the handles used: drags first (groups 1..k), then anchors (group 0)
    drag_starts, drag_ends : (k,2) float64 pixels
    achieved : (k,2) float64, projections of the deformed handle points (compare with drag_ends)
    displacement : (h,w,2) float32, backward displacement of the warp (output pixel -> source)
    method : the deformer's name; params : its parameters
    """

    image: np.ndarray
    fit: Any
    vertices: np.ndarray
    handles: Handles
    drag_starts: np.ndarray
    drag_ends: np.ndarray
    achieved: np.ndarray
    displacement: np.ndarray
    method: str
    params: dict[str, Any]

    @property
    def errors(self) -> np.ndarray:
        """``(k,)`` pixel distance between each drag's end and where its point went."""
        return np.linalg.norm(self.achieved - self.drag_ends, axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "params": {k: v if isinstance(v, (bool, int, float, str, type(None))) else repr(v)
                       for k, v in self.params.items()},
            "drags": [{"start": s.tolist(), "end": e.tolist(), "achieved": a.tolist(), "error_px": float(d)}
                      for s, e, a, d in zip(self.drag_starts, self.drag_ends, self.achieved, self.errors,
                                            strict=True)],
            "anchors": int((self.handles.groups == 0).sum()),
        }


def _as_drags(drags: Any) -> np.ndarray:
    try:
        D = np.asarray(drags, np.float64)
    except (TypeError, ValueError):
        raise HandleError("drags must be (x0, y0, x1, y1) numbers") from None
    if D.ndim == 1 and D.size == 4:
        D = D[None]
    if D.ndim != 2 or D.shape[1] != 4 or len(D) == 0:
        raise HandleError(f"drags must be a non-empty list of (x0, y0, x1, y1), got shape {D.shape}")
    if not np.isfinite(D).all():
        raise HandleError("drags contain NaN or infinite values")
    return D


def default_anchors(model: MorphableModel, V: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """Vertices of ``V (N,3)`` farther than ``radius`` (a fraction of the outer-eye-corner distance)
    from every point of ``points (k,3)``."""
    lm = model.landmark_vertices
    a, b = lm[RIGHT_EYE_OUTER], lm[LEFT_EYE_OUTER]
    eyes = float(np.linalg.norm(model.mean[a] - model.mean[b])) if a >= 0 and b >= 0 \
        else float(np.linalg.norm(np.ptp(model.mean, axis=0))) / 2
    d = np.min(np.linalg.norm(V[:, None, :] - points[None, :, :], axis=2), axis=1)
    return np.flatnonzero(d > radius * eyes)


def edit_photo(
    img: np.ndarray,
    landmarks: np.ndarray,
    drags: Any,
    *,
    method: str = "face-ik",
    anchors: Any = None,
    params: dict[str, Any] | None = None,
    model: MorphableModel | None = None,
    anchor_radius: float | None = 0.6,
    anchor_weight: float = 5e-4,
    fade: float = 0.15,
    fit: Any = None,
    fit_params: dict[str, Any] | None = None,
) -> EditResult:
    """Edit a face photo by dragging points of the face.

    Parameters
    ----------
    img : (h,w), (h,w,3) or (h,w,4) uint8/uint16 photo
    landmarks : (68,2) float64 ibug landmarks (NaN: missing)
    drags : (k,4) float64, each ``(x0, y0, x1, y1)`` in pixels: from a point on the face to its target
    method : a registered deformer's name (``igl-face plugins --kind deformer``)
    anchors : (a,2) float64 pixels on the face whose surface points stay still
    params : the deformer's parameters (over ``EDIT_DEFAULTS``)
    model : the morphable model (default ``load_model("sfm")``)
    anchor_radius : for methods without ``needs_model``: fix the vertices farther than this from
        all drags (a fraction of the outer-eye-corner distance); None: only ``anchors``
    anchor_weight : for methods that need the model and take soft handles (Face IK), those far
        vertices are soft handles of this weight (the drags and ``anchors`` weigh 1)
    fade : the width of the fade between the face's motion and the still background, as a
        fraction of the face's size in the image (the diagonal of its bounding box)
    fit : a fit already made (``igl_face.fit`` result), to skip fitting
    fit_params : keyword arguments for ``igl_face.fit``

    Raises ``DeformError`` when a drag or anchor starts off the face, or the deformer cannot apply.
    """
    D = _as_drags(drags)
    col, _ = colour_layout(img, "image")
    h, w = col.shape[:2]
    if fit is None:
        fit = fit_photo(img, landmarks, model, "landmarks", **(fit_params or {}))
    model = fit_model(fit)
    cls = registry.get("deformer", method)
    defaults = {k: v for k, v in EDIT_DEFAULTS.get(method, {}).items() if k in cls.param_names()}
    p = {**defaults, **(params or {})}
    deformer = registry.create("deformer", method, **p)
    cam = fit.camera
    mesh = fit.mesh
    F = np.asarray(model.faces)
    V0 = np.asarray(fit.vertices, np.float64)
    starts, ends = D[:, :2], D[:, 2:]
    handles = drag_handles(fit, D, anchors, (w, h), cls.capabilities, anchor_radius, anchor_weight)
    prepared = deformer.prepare(mesh, handles)
    V1 = np.asarray(prepared.solve(handles.targets), np.float64)
    achieved = cam.project(handles.points(V1)[: len(D)])

    try:
        region = mouth_region(model)
    except ModelError:  # a model without lip landmarks: no mouth hole to close
        V0c, V1c, Fc = V0, V1, F
    else:
        V0c, Fc = mouth_cap(V0, F, region)
        V1c, _ = mouth_cap(V1, F, region)
    disp = warp_field(cam.to_image(V1c), cam.project(V0c), Fc, (w, h), fade)
    out = warp_image(img, disp)
    return EditResult(out, fit, V1, handles, starts, ends, achieved, disp, method, deformer.get_params())


def drag_handles(fit: Any, D: np.ndarray, anchors: Any, size: tuple[int, int], capabilities: frozenset[str],
                 anchor_radius: float | None, anchor_weight: float) -> Handles:
    """The handles of photo drags ``D (k,4)`` on a fit: each drag start's visible surface point (groups
    1..k) goes to the same-depth point under its end; ``anchors`` (pixels) and, for the deformers
    that take them, the vertices far from every drag stay still (group 0)."""
    model = fit_model(fit)
    cam = fit.camera
    F = np.asarray(model.faces)
    V0 = np.asarray(fit.vertices, np.float64)
    V0_img = cam.to_image(V0)
    rest = rasterize(V0_img, F, size)
    starts, ends = D[:, :2], D[:, 2:]
    fid, bary = lookup(rest, starts)
    if (fid < 0).any():
        i = int(np.flatnonzero(fid < 0)[0])
        raise DeformError(f"drag {i + 1} starts off the face at ({starts[i, 0]:g}, {starts[i, 1]:g}): "
                          "start it on a pixel the fitted face covers")
    depth = np.einsum("kj,kj->k", bary, V0_img[F[fid], 2])
    targets = cam.unproject(ends, depth)
    h_faces, h_bary, h_targets = [fid], [bary], [targets]
    groups = [np.arange(1, len(D) + 1)]
    vert_anchor = np.zeros(0, np.int64)
    if anchors is not None and len(np.atleast_1d(anchors)):
        A = np.asarray(anchors, np.float64).reshape(-1, 2)
        afid, abary = lookup(rest, A)
        if (afid < 0).any():
            i = int(np.flatnonzero(afid < 0)[0])
            raise DeformError(f"anchor {i + 1} at ({A[i, 0]:g}, {A[i, 1]:g}) is off the face")
        h_faces.append(afid)
        h_bary.append(abary)
        h_targets.append(np.einsum("kj,kjd->kd", abary, V0[F[afid]]))
        groups.append(np.zeros(len(A), np.int64))
    soft = "needs_model" in capabilities and "soft_handles" in capabilities
    if anchor_radius is not None and ("needs_model" not in capabilities or soft):
        handle_pts = np.einsum("kj,kjd->kd", bary, V0[F[fid]])
        vert_anchor = default_anchors(model, V0, handle_pts, float(anchor_radius))
        vert_anchor = vert_anchor[~np.isin(vert_anchor, F[np.concatenate(h_faces)])]
    return _handles(F, np.concatenate(h_faces), np.concatenate(h_bary), np.concatenate(h_targets),
                    np.concatenate(groups), vert_anchor, V0, "surface_handles" in capabilities,
                    anchor_weight if soft else None)


def _handles(F: np.ndarray, fid: np.ndarray, bary: np.ndarray, targets: np.ndarray, groups: np.ndarray,
             anchor_vertices: np.ndarray, V0: np.ndarray, surface: bool,
             anchor_weight: float | None) -> Handles:
    """Surface-point handles (or, for a method without ``surface_handles``, each point's nearest
    corner) followed by vertex anchors at rest; soft (weights 1 and ``anchor_weight``) if given."""
    verts = F[fid]
    if not surface:
        corner = verts[np.arange(len(fid)), np.argmax(bary, axis=1)]
        verts = np.repeat(corner[:, None], 3, axis=1)
        bary = np.tile([1.0, 0.0, 0.0], (len(fid), 1))
    av = np.repeat(anchor_vertices[:, None], 3, axis=1)
    ab = np.tile([1.0, 0.0, 0.0], (len(anchor_vertices), 1))
    weights = None if anchor_weight is None else np.concatenate(
        [np.ones(len(fid)), np.full(len(anchor_vertices), float(anchor_weight))])
    return Handles(np.vstack([verts, av]), np.vstack([bary, ab]), np.vstack([targets, V0[anchor_vertices]]),
                   weights=weights, groups=np.concatenate([groups, np.zeros(len(anchor_vertices), np.int64)]))


def warp_field(V1_img: np.ndarray, V0_xy: np.ndarray, F: np.ndarray, size: tuple[int, int],
               fade: float = 0.15, rim: int = 2) -> np.ndarray:
    """Backward displacement ``(h,w,2) float32`` taking the rest projection to the deformed one.

    ``V1_img (n,3)``: deformed vertices in image space (x, y, depth); ``V0_xy (n,2)``: their rest
    projections. Inside the deformed mesh's visible projection, each pixel's displacement points to
    the same surface point on the rest projection (a piecewise affine map). The outermost ``rim``
    pixels of the projection (edge-on triangles at the silhouette, whose rest positions are
    unreliable) and everything outside take the displacement of the face's edge, extended by
    normalised convolution summed over Gaussian scales from 1 pixel to the fade width (smooth, and
    dominated by the nearest edge pixels next to the face, so continuous there), times a smoothstep
    of the distance that reaches 0 at ``fade`` times the face's bounding-box diagonal.
    """
    w, h = size
    ras = rasterize(V1_img, F, (w, h))
    disp = np.zeros((h, w, 2), np.float32)
    if not ras.mask.any():
        return disp
    m = ras.mask
    src = interpolate(ras, V0_xy)
    cx, cy = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    inner = np.zeros((h, w, 2), np.float32)
    inner[m, 0] = src[m, 0] - cx[m]
    inner[m, 1] = src[m, 1] - cy[m]
    ys, xs = np.nonzero(m)
    diag = float(np.hypot(np.ptp(xs) + 1, np.ptp(ys) + 1))
    reach = max(fade * diag, 2.0)
    k3 = np.ones((3, 3), np.uint8)
    core = cv2.erode(m.astype(np.uint8), k3, iterations=rim) > 0 if rim > 0 else m
    if not core.any():
        core = m
    dist = cv2.distanceTransform((~core).astype(np.uint8), cv2.DIST_L2, 5)
    ring = (core & (cv2.erode(core.astype(np.uint8), k3) == 0)).astype(np.float32)
    by, bx = np.nonzero(dist <= reach + 1)
    box = np.s_[by.min():by.max() + 1, bx.min():bx.max() + 1]
    r = ring[box]
    vr = inner[box] * r[..., None]
    num = np.zeros_like(vr)
    den = np.zeros_like(r)
    sigma = 1.0
    while sigma <= 2 * reach:
        num += _blur(vr, sigma)
        den += _blur(r, sigma)
        sigma *= 2.0
    ext = np.zeros_like(inner)
    ext[box] = num / np.maximum(den, 1e-12)[..., None]
    t = np.clip(1.0 - dist / reach, 0.0, 1.0)
    wgt = (t * t * (3.0 - 2.0 * t)).astype(np.float32)
    disp = np.where(core[..., None], inner, ext * wgt[..., None]).astype(np.float32)
    disp[~np.isfinite(disp)] = 0.0
    return disp


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of ``a``; wide ones on an area-downsampled copy (a Gaussian pyramid step)."""
    if sigma <= 4.0:
        return cv2.GaussianBlur(a, (0, 0), sigma)
    h, w = a.shape[:2]
    f = sigma / 2.0
    small = cv2.resize(a, (max(1, round(w / f)), max(1, round(h / f))), interpolation=cv2.INTER_AREA)
    return cv2.resize(cv2.GaussianBlur(small, (0, 0), 2.0), (w, h), interpolation=cv2.INTER_LINEAR)


def warp_image(img: np.ndarray, disp: np.ndarray) -> np.ndarray:
    """Warp ``img`` backwards by ``disp (h,w,2)``: ``out(p) = img(p + disp(p))`` (bilinear).

    Pixels with zero displacement are copied exactly; alpha and grey images keep their layout.
    """
    a = np.asarray(img)
    h, w = a.shape[:2]
    moved = (disp != 0).any(axis=2)
    out = a.copy()
    if not moved.any():
        return out
    ys, xs = np.nonzero(moved)
    pad = int(np.ceil(np.abs(disp).max())) + 2
    y0, y1 = max(0, ys.min() - pad), min(h, ys.max() + 1 + pad)
    x0, x1 = max(0, xs.min() - pad), min(w, xs.max() + 1 + pad)
    c, r = np.meshgrid(np.arange(x0, x1, dtype=np.float32), np.arange(y0, y1, dtype=np.float32))
    mapx = c + disp[y0:y1, x0:x1, 0]
    mapy = r + disp[y0:y1, x0:x1, 1]
    warped = cv2.remap(np.ascontiguousarray(a), mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if a.ndim == 3 and warped.ndim == 2:
        warped = warped[:, :, None]
    sel = moved[y0:y1, x0:x1]
    region = out[y0:y1, x0:x1]
    region[sel] = warped[sel]
    return out
