"""Headless pictures of meshes side by side: flat Lambert shading, coloured by displacement.

Drawn with matplotlib's Agg canvas (no display, no global pyplot state): each mesh is projected
orthographically by one camera shared by every panel, its triangles sorted back to front
(painter's algorithm) and filled with the colour of their displacement from the rest mesh times
a two-sided Lambert term. Large meshes are decimated for the picture only: the rest mesh is
simplified once (``fast_simplification``, quadric edge collapse) and every result is drawn on
the same coarse connectivity, each coarse vertex at the mean of the fine vertices it merged.
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from igl_face.errors import IglFaceError
from igl_face.files import atomic_path

HANDLE_COLOR = "#56b4e9"
"""Handle points on the rest mesh: Okabe-Ito sky blue (as the overlay's palette, colour-blind safe)."""
TARGET_COLOR = "#e69f00"
"""Handle targets and the arrows to them: Okabe-Ito orange."""
PANEL_INCHES = (3.2, 3.6)
COLORBAR_INCHES = 1.1
MAX_COLUMNS = 5


@dataclass(frozen=True)
class View:
    """How a picture looks at a mesh (orthographic): ``toward`` points from the scene to the viewer,
    ``up`` is screen-up. Not the fitted camera of a photo (``igl_face.fitting.camera.Camera``)."""

    toward: np.ndarray  # (3,)
    up: np.ndarray  # (3,)

    @property
    def right(self) -> np.ndarray:
        return np.cross(self.up, self.toward)

    def project(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Screen coordinates ``(n,2)`` and depth ``(n,)`` (larger is nearer) of points ``V (n,3)``."""
        return np.c_[V @ self.right, V @ self.up], V @ self.toward


def auto_camera(V: np.ndarray, F: np.ndarray) -> View:
    """A camera looking along the world axis closest to the mesh's thinnest principal direction.

    Screen-up is the positive world axis closest to the longest principal direction; the viewer
    sits on the positive side (as libigl's viewer does for +z) unless clearly more front-facing
    area faces the negative side (an open surface such as a face scan seen from behind).
    """
    X = V - V.mean(axis=0)
    _, vecs = np.linalg.eigh(X.T @ X)
    axes = np.eye(3)
    view_axis = int(np.argmax(np.abs(vecs[:, 0])))
    rest = [a for a in range(3) if a != view_axis]
    up_axis = max(rest, key=lambda a: abs(vecs[a, 2]))
    toward = axes[view_axis].copy()
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # area-weighted normals
    front, back = (N @ toward).clip(min=0).sum(), (-(N @ toward)).clip(min=0).sum()
    if back > 1.05 * front:  # a closed mesh shows as much area from both sides: keep +axis
        toward = -toward
    up = axes[up_axis].copy()
    return View(toward, up)


def axis_camera(view: str) -> View:
    """The camera looking from world axis ``view`` (``"+z"``, ``"-x"``, ...) at the scene.

    Screen-up is +y, or +z when looking along y.
    """
    axes = {"x": 0, "y": 1, "z": 2}
    v = view.strip().lower()
    sign = -1.0 if v.startswith("-") else 1.0
    a = axes.get(v.lstrip("+-"))
    if a is None or len(v.lstrip("+-")) != 1:
        raise IglFaceError(f"view {view!r}: expected one of +x, -x, +y, -y, +z, -z")
    toward = np.zeros(3)
    toward[a] = sign
    up = np.array([0.0, 0.0, 1.0]) if a == 1 else np.array([0.0, 1.0, 0.0])
    return View(toward, up)


def decimation(V: np.ndarray, F: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Coarse faces and a fine-to-coarse vertex map for drawing, or ``None`` if ``F`` is small enough.

    Returns ``(F_coarse (m',3) int64, mapping (n,) int64)``; a coarse vertex is drawn at the mean
    of the fine vertices mapped to it, so every result shares the coarse connectivity.
    """
    if len(F) <= max_faces:
        return None
    import fast_simplification

    Vc = np.array(V, dtype=np.float64, order="C")
    Fc = np.array(F, dtype=np.int32, order="C")
    _, _, collapses = fast_simplification.simplify(Vc, Fc, target_count=max_faces, return_collapses=True)
    _, Fd, mapping = fast_simplification.replay_simplification(Vc, Fc, collapses)
    mapping = np.asarray(mapping, np.int64)
    if mapping.min() < 0:  # unreferenced vertices: draw them nowhere
        mapping = np.where(mapping < 0, 0, mapping)
    return np.asarray(Fd, np.int64), mapping


def _coarse(V: np.ndarray, mapping: np.ndarray, n_coarse: int) -> np.ndarray:
    counts = np.bincount(mapping, minlength=n_coarse).astype(np.float64)
    out = np.stack([np.bincount(mapping, weights=V[:, d], minlength=n_coarse) for d in range(3)], axis=1)
    return out / np.maximum(counts, 1.0)[:, None]


def upright_cameras(V: np.ndarray, F: np.ndarray) -> tuple[View, View]:
    """A front and a side camera with the mesh's up axis up.

    Mesh files put up on +y and the front towards +z (libigl's viewer looks from +z; OBJ and OFF
    as libigl's tutorials write them, the Surrey Face Model, face scans such as the shared
    ``face.obj``), so screen-up is +y (+z if the mesh is flat in y: a sheet in the xz plane) and
    the front camera looks from +z, or from -z when the surface clearly faces -z (an open surface
    seen from behind otherwise), or along x when the mesh shows z hardly any area (a sheet in the
    yz plane). The side camera looks along the other horizontal axis from its positive side.
    """
    V = np.asarray(V, np.float64)
    ext = V.max(axis=0) - V.min(axis=0)
    up_axis = 1 if ext[1] > 1e-3 * ext.max() else 2
    horizontal = [a for a in range(3) if a != up_axis]
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # area-weighted normals
    net = {a: float(N[:, a].sum()) for a in horizontal}
    total = {a: float(np.abs(N[:, a]).sum()) for a in horizontal}
    front_axis = horizontal[-1]  # z (or y for a sheet in xz)
    other = horizontal[0]
    if total[front_axis] < 0.3 * total[other]:
        front_axis = other
    sign = -1.0 if net[front_axis] < -0.2 * max(total[front_axis], 1e-300) else 1.0
    toward = np.zeros(3)
    toward[front_axis] = sign
    side_axis = next(a for a in horizontal if a != front_axis)
    up = np.zeros(3)
    up[up_axis] = 1.0
    side = np.zeros(3)
    side[side_axis] = 1.0
    return View(toward, up), View(side, up)


def camera_label(cam: View) -> str:
    """``"+z"``-style name of the axis a camera looks from (or ``"custom"``)."""
    a = int(np.argmax(np.abs(cam.toward)))
    if abs(cam.toward[a]) < 0.999:
        return "custom"
    return ("+" if cam.toward[a] > 0 else "-") + "xyz"[a]


def figure_size(n_panels: int, dpi: int = 100, n_views: int = 1, caption_lines: int = 0) -> tuple[int, int]:
    """``(width, height)`` in pixels of a picture with ``n_panels`` panels (rest mesh included),
    each drawn from ``n_views`` cameras, with ``caption_lines`` lines of caption below."""
    cols = min(n_panels, MAX_COLUMNS)
    rows = -(-n_panels // MAX_COLUMNS) * n_views
    return (round((cols * PANEL_INCHES[0] + COLORBAR_INCHES) * dpi),
            round((rows * PANEL_INCHES[1] + _caption_inches(caption_lines)) * dpi))


def _caption_inches(lines: int) -> float:
    return 0.0 if lines <= 0 else 0.15 + 0.14 * lines


def per_vertex(face_values: np.ndarray, F: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` mean of the values ``(m,)`` of the faces around each vertex (0 where none)."""
    F = np.asarray(F, np.int64)
    s = np.bincount(F.ravel(), weights=np.repeat(face_values, 3), minlength=n)
    c = np.bincount(F.ravel(), minlength=n)
    return s / np.maximum(c, 1)


def draw_meshes(
    path: str | os.PathLike[str],
    V0: np.ndarray,
    F: np.ndarray,
    panels: Sequence[tuple[str, np.ndarray | None, str]],
    *,
    rest_points: np.ndarray | None = None,
    targets: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    max_faces: int = 8000,
    camera: View | None = None,
    cameras: Sequence[View] | None = None,
    face_values: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    colour_label: str = "displacement",
    caption: Sequence[str] = (),
    failed: Sequence[str] = (),
    dpi: int = 100,
    title: str = "",
) -> tuple[int, int]:
    """Draw the rest mesh and each result side by side into a PNG at ``path`` (atomically).

    Parameters
    ----------
    V0 : (n,3) float64 rest vertices; F : (m,3) int64 faces.
    panels : ``(title, V (n,3) or None, note)`` per result; ``V=None`` draws the note alone.
    rest_points : (k,3) handle points on the rest mesh, marked on the rest panel, with arrows to
        ``targets (k,3)``, which are marked on every result panel. With many handles, a seeded
        subset of 40 is marked and arrows join the centroids of each of their ``groups (k,)``.
    max_faces : meshes with more faces are decimated for the picture (values are computed on
        the full mesh and averaged onto the coarse one).
    camera, cameras : one camera, or several (one row of panels each; default: ``camera``, else
        ``auto_camera``).
    face_values : ``(V0, V, F) -> (m,)`` per-face value to colour by (default: displacement), on
        one colour scale for every panel (clipped at the 99th percentile), labelled ``colour_label``.
    caption : lines written under the panels (methods skipped, statistics).
    failed : titles of panels to mark as failed (title in red).

    Returns
    -------
    ``(width, height)`` of the picture in pixels (``figure_size(len(panels) + 1, dpi, ...)``).
    """
    import matplotlib
    from matplotlib import colors
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    V0 = np.asarray(V0, np.float64)
    F = np.asarray(F, np.int64)
    cams = list(cameras) if cameras else [camera or auto_camera(V0, F)]
    dec = decimation(V0, F, max_faces)
    Fd = F if dec is None else dec[0]

    meshes = [("rest mesh", V0, "")] + [(t, None if V is None else np.asarray(V, np.float64), n)
                                        for t, V, n in panels]
    values, vmax = _face_colours(meshes, V0, F, face_values, dec is None)
    norm = colors.Normalize(0.0, vmax)
    cmap = matplotlib.colormaps["viridis"]

    n = len(meshes)
    cols, blocks = min(n, MAX_COLUMNS), -(-n // MAX_COLUMNS)
    nv = len(cams)
    cap_in = _caption_inches(len(caption))
    W = cols * PANEL_INCHES[0] + COLORBAR_INCHES
    H = blocks * nv * PANEL_INCHES[1] + cap_in
    fig = Figure(figsize=(W, H), dpi=dpi)
    FigureCanvasAgg(fig)
    pw, ph = PANEL_INCHES[0] / W, PANEL_INCHES[1] / H
    failed_set = set(failed)
    for j, cam in enumerate(cams):
        pts2 = [cam.project(V)[0] for _, V, _ in meshes if V is not None]
        if targets is not None:
            pts2.append(cam.project(np.asarray(targets, np.float64))[0])
        allp = np.vstack(pts2)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        half = 0.54 * max(float((hi - lo).max()), 1e-12)
        mid = 0.5 * (lo + hi)
        light = cam.toward + 0.35 * cam.up + 0.25 * cam.right
        light /= np.linalg.norm(light)
        marks = _handle_marks(cam, rest_points, targets, groups)
        for i, ((name, V, note), fv) in enumerate(zip(meshes, values, strict=True)):
            b, c = divmod(i, MAX_COLUMNS)
            r = b * nv + j
            ax = fig.add_axes((c * pw + 0.02 * pw, 1 - (r + 1) * ph + 0.04 * ph, 0.96 * pw, 0.78 * ph))
            ax.set_axis_off()
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_aspect("equal")
            label = f"{name}  [{camera_label(cam)} view]" if nv > 1 else name
            fig.text(c * pw + 0.5 * pw, 1 - r * ph - 0.03 * ph, label, ha="center", va="top", fontsize=9,
                     fontweight="bold", color="#c00000" if name in failed_set else "black")
            if note and j == 0:
                fig.text(c * pw + 0.5 * pw, 1 - r * ph - 0.08 * ph, "\n".join(textwrap.wrap(note, 48)[:5]),
                         ha="center", va="top", fontsize=6)
            if V is None:
                continue
            rgb = None
            Vd = V if dec is None else _coarse(V, dec[1], int(dec[1].max()) + 1)
            if fv is not None:
                face_v = fv if dec is None else \
                    _coarse(np.c_[fv, fv, fv], dec[1], len(Vd))[:, 0][Fd].mean(axis=1)
                rgb = cmap(norm(face_v))[:, :3]
            _draw_surface(ax, Vd, Fd, cam, light, rgb)
            _draw_handles(ax, cam, i == 0, rest_points, targets, marks, half)
    _decorate(fig, norm, cmap, colour_label, caption, title, rest_points is not None, targets is not None,
              cap_in, W, H)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return figure_size(n, dpi, nv, len(caption))


def _face_colours(meshes: Sequence[tuple[str, np.ndarray | None, str]], V0: np.ndarray, F: np.ndarray,
                  face_values: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None,
                  full: bool) -> tuple[list[np.ndarray | None], float]:
    """Each result's per-face (``full``) or per-vertex value, and the top of the shared scale (the
    99th percentile, so one outlier does not wash out the rest)."""
    values: list[np.ndarray | None] = [None]
    for _, V, _ in meshes[1:]:
        if V is None:
            values.append(None)
            continue
        fv = np.linalg.norm(V - V0, axis=1)[F].mean(axis=1) if face_values is None else face_values(V0, V, F)
        fv = np.where(np.isfinite(fv), fv, 0.0)
        values.append(fv if full else per_vertex(fv, F, len(V0)))
    finite = [v for v in values if v is not None and v.size]
    vmax = float(np.percentile(np.concatenate(finite), 99)) if finite else 0.0
    if not vmax > 0:
        vmax = max([float(v.max()) for v in finite] + [0.0]) or 1.0
    return values, vmax


def _draw_handles(ax: Any, cam: View, rest: bool, rest_points: np.ndarray | None, targets: np.ndarray | None,
                  marks: tuple, half: float) -> None:
    """Handles on the rest panel (discs, arrows to their targets), targets (crosses) on the others."""
    marked, arrows, msize = marks
    if rest and rest_points is not None:
        rp = cam.project(np.asarray(rest_points, np.float64))[0]
        ax.scatter(rp[marked, 0], rp[marked, 1], s=msize, c=HANDLE_COLOR, edgecolors="black",
                   linewidths=0.4, zorder=3, label="handle")
        for a, bb in arrows:
            if np.linalg.norm(bb - a) > 1e-3 * half:
                ax.annotate("", xy=bb, xytext=a, zorder=4,
                            arrowprops={"arrowstyle": "->", "color": TARGET_COLOR, "lw": 1.2})
    elif not rest and targets is not None:
        tp = cam.project(np.asarray(targets, np.float64))[0]
        ax.scatter(tp[marked, 0], tp[marked, 1], s=msize * 1.6, c=TARGET_COLOR, marker="X",
                   edgecolors="black", linewidths=0.4, zorder=3, label="handle target")


def _decorate(fig: Any, norm: Any, cmap: Any, colour_label: str, caption: Sequence[str], title: str,
              handles: bool, targets: bool, cap_in: float, W: float, H: float) -> None:
    """The legend of the handle marks, the colour bar, the caption and the title."""
    from matplotlib import cm

    if handles:
        from matplotlib.lines import Line2D

        legend = [Line2D([], [], ls="none", marker="o", mfc=HANDLE_COLOR, mec="black", mew=0.4, ms=5,
                         label="handle (rest)")]
        if targets:
            legend.append(Line2D([], [], ls="none", marker="X", mfc=TARGET_COLOR, mec="black", mew=0.4,
                                 ms=6, label="handle target"))
        fig.legend(handles=legend, loc="lower right", fontsize=7, frameon=False,
                   bbox_to_anchor=(1 - 0.02 * COLORBAR_INCHES / W, cap_in / H))
    top = cap_in / H
    cax = fig.add_axes((1 - 0.75 * COLORBAR_INCHES / W, top + 0.12 * (1 - top), 0.15 * COLORBAR_INCHES / W,
                        0.72 * (1 - top)))
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax, label=colour_label)
    for k, line in enumerate(caption):
        fig.text(0.005, (cap_in - 0.1 - 0.14 * k) / H, line, ha="left", va="top", fontsize=7)
    if title:
        fig.text(0.995, 0.003, title, ha="right", va="bottom", fontsize=7, color="#555555")


def _draw_surface(ax: object, Vd: np.ndarray, Fd: np.ndarray, cam: View, light: np.ndarray,
                  rgb: np.ndarray | None) -> None:
    """Fill the triangles ``Fd`` of ``Vd`` back to front, Lambert-shaded, in colours ``rgb (m,3)``
    (grey when ``None``)."""
    from matplotlib.collections import PolyCollection

    P2, depth = cam.project(Vd)
    T = Vd[Fd]
    N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    ln = np.linalg.norm(N, axis=1)
    keep = ln > 0
    shade = 0.25 + 0.75 * np.abs((N[keep] / ln[keep, None]) @ light)
    base = np.full((int(keep.sum()), 3), 0.78) if rgb is None else rgb[keep]
    col = base * shade[:, None]
    order = np.argsort(depth[Fd[keep]].mean(axis=1), kind="stable")
    ax.add_collection(PolyCollection(P2[Fd[keep][order]], facecolors=col[order], edgecolors="none",
                                     antialiaseds=False))


def _handle_marks(
    cam: View, rest_points: np.ndarray | None, targets: np.ndarray | None, groups: np.ndarray | None,
    most: int = 40,
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]], float]:
    """Which handles to mark, the arrows (screen start, end) to draw, and the marker size."""
    if rest_points is None:
        return np.zeros(0, np.int64), [], 0.0
    k = len(rest_points)
    marked = np.arange(k)
    if k > most:
        marked = np.sort(np.random.default_rng(0).choice(k, most, replace=False))
    if targets is None:
        return marked, [], 14.0 if k <= most else 8.0
    rp = cam.project(np.asarray(rest_points, np.float64))[0]
    tp = cam.project(np.asarray(targets, np.float64))[0]
    if k > most:
        g = np.zeros(k, np.int64) if groups is None else np.asarray(groups)
        arrows = [(rp[g == x].mean(axis=0), tp[g == x].mean(axis=0)) for x in np.unique(g)]
    else:
        arrows = list(zip(rp, tp, strict=True))
    return marked, arrows, 14.0 if k <= most else 8.0
