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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from igl_face.errors import IglFaceError
from igl_face.files import atomic_path

PANEL_INCHES = (3.2, 3.6)
COLORBAR_INCHES = 1.1
MAX_COLUMNS = 5


@dataclass(frozen=True)
class Camera:
    """An orthographic camera: ``toward`` points from the scene to the viewer, ``up`` is screen-up."""

    toward: np.ndarray  # (3,)
    up: np.ndarray  # (3,)

    @property
    def right(self) -> np.ndarray:
        return np.cross(self.up, self.toward)

    def project(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Screen coordinates ``(n,2)`` and depth ``(n,)`` (larger is nearer) of points ``V (n,3)``."""
        return np.c_[V @ self.right, V @ self.up], V @ self.toward


def auto_camera(V: np.ndarray, F: np.ndarray) -> Camera:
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
    return Camera(toward, up)


def axis_camera(view: str) -> Camera:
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
    return Camera(toward, up)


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


def figure_size(n_panels: int, dpi: int = 100) -> tuple[int, int]:
    """``(width, height)`` in pixels of a picture with ``n_panels`` panels (rest mesh included)."""
    cols = min(n_panels, MAX_COLUMNS)
    rows = -(-n_panels // MAX_COLUMNS)
    return (round((cols * PANEL_INCHES[0] + COLORBAR_INCHES) * dpi), round(rows * PANEL_INCHES[1] * dpi))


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
    camera: Camera | None = None,
    dpi: int = 100,
    title: str = "",
) -> tuple[int, int]:
    """Draw the rest mesh and each result side by side into a PNG at ``path`` (atomically).

    Parameters
    ----------
    V0 : (n,3) float64 rest vertices; F : (m,3) int64 faces.
    panels : ``(title, V (n,3) or None, note)`` per result; ``V=None`` draws the note alone
        (for a method that was skipped).
    rest_points : (k,3) handle points on the rest mesh, marked on the rest panel, with arrows to
        ``targets (k,3)``, which are marked on every result panel. With many handles, a seeded
        subset of 40 is marked and arrows join the centroids of each of their ``groups (k,)``.
    max_faces : meshes with more faces are decimated for the picture.

    Returns
    -------
    ``(width, height)`` of the picture in pixels (``figure_size(len(panels) + 1, dpi)``).
    """
    import matplotlib
    from matplotlib import cm, colors
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    V0 = np.asarray(V0, np.float64)
    F = np.asarray(F, np.int64)
    cam = camera or auto_camera(V0, F)
    dec = decimation(V0, F, max_faces)
    Fd = F if dec is None else dec[0]

    def drawn(V: np.ndarray) -> np.ndarray:
        return V if dec is None else _coarse(V, dec[1], int(dec[1].max()) + 1)

    meshes = [("rest mesh", V0, "")] + [(t, None if V is None else np.asarray(V, np.float64), n)
                                        for t, V, n in panels]
    disps = [None if V is None else np.linalg.norm(V - V0, axis=1) for _, V, _ in meshes]
    vmax = max([float(d.max()) for d in disps if d is not None] + [0.0]) or 1.0
    norm = colors.Normalize(0.0, vmax)
    cmap = matplotlib.colormaps["viridis"]

    pts2 = [cam.project(V)[0] for _, V, _ in meshes if V is not None]
    if targets is not None:
        pts2.append(cam.project(np.asarray(targets, np.float64))[0])
    allp = np.vstack(pts2)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    half = 0.54 * max(float((hi - lo).max()), 1e-12)
    mid = 0.5 * (lo + hi)
    light = cam.toward + 0.35 * cam.up + 0.25 * cam.right
    light /= np.linalg.norm(light)

    marked, arrows, msize = _handle_marks(cam, rest_points, targets, groups)
    n = len(meshes)
    cols, rows = min(n, MAX_COLUMNS), -(-n // MAX_COLUMNS)
    W = cols * PANEL_INCHES[0] + COLORBAR_INCHES
    H = rows * PANEL_INCHES[1]
    fig = Figure(figsize=(W, H), dpi=dpi)
    FigureCanvasAgg(fig)
    pw, ph = PANEL_INCHES[0] / W, PANEL_INCHES[1] / H
    for i, ((name, V, note), d) in enumerate(zip(meshes, disps, strict=True)):
        r, c = divmod(i, MAX_COLUMNS)
        ax = fig.add_axes((c * pw + 0.02 * pw, 1 - (r + 1) * ph + 0.04 * ph, 0.96 * pw, 0.80 * ph))
        ax.set_axis_off()
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal")
        fig.text(c * pw + 0.5 * pw, 1 - r * ph - 0.03 * ph, name, ha="center", va="top", fontsize=10,
                 fontweight="bold")
        if note:
            fig.text(c * pw + 0.5 * pw, 1 - r * ph - 0.09 * ph, "\n".join(textwrap.wrap(note, 42)),
                     ha="center", va="top", fontsize=7)
        if V is None:
            continue
        Vd = drawn(V)
        dd = drawn(np.c_[d, d, d])[:, 0]
        P2, depth = cam.project(Vd)
        T = Vd[Fd]
        N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        ln = np.linalg.norm(N, axis=1)
        keep = ln > 0
        shade = 0.25 + 0.75 * np.abs((N[keep] / ln[keep, None]) @ light)
        face_d = dd[Fd[keep]].mean(axis=1)
        rgb = cmap(norm(face_d))[:, :3] * shade[:, None]
        order = np.argsort(depth[Fd[keep]].mean(axis=1), kind="stable")
        polys = P2[Fd[keep][order]]
        ax.add_collection(PolyCollection(polys, facecolors=rgb[order], edgecolors="none",
                                         antialiaseds=False))
        if i == 0 and rest_points is not None:
            rp = cam.project(np.asarray(rest_points, np.float64))[0]
            ax.scatter(rp[marked, 0], rp[marked, 1], s=msize, c="#ff3030", edgecolors="black",
                       linewidths=0.3, zorder=3)
            for a, b in arrows:
                if np.linalg.norm(b - a) > 1e-3 * half:
                    ax.annotate("", xy=b, xytext=a, zorder=4,
                                arrowprops={"arrowstyle": "->", "color": "#d01010", "lw": 1.0})
        elif targets is not None:
            tp = cam.project(np.asarray(targets, np.float64))[0]
            ax.scatter(tp[marked, 0], tp[marked, 1], s=msize, c="#ff3030", marker="x", linewidths=0.8,
                       zorder=3)
    cax = fig.add_axes((1 - 0.75 * COLORBAR_INCHES / W, 0.12, 0.15 * COLORBAR_INCHES / W, 0.72))
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax, label="displacement")
    if title:
        fig.text(0.005, 0.005, title, ha="left", va="bottom", fontsize=7, color="#555555")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return figure_size(n, dpi)


def _handle_marks(
    cam: Camera, rest_points: np.ndarray | None, targets: np.ndarray | None, groups: np.ndarray | None,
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
