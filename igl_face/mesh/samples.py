"""Small deterministic sample meshes, each with a handle set describing a sensible test drag.

- ``bar``: the surface of a 4 x 1 x 1 box (a triangulated grid, no interior), one end fixed (group 0),
  the other end (group 1) twisted 45 degrees about the bar's axis and bent 20 degrees down: the classic
  bend-and-twist test of ARAP and Laplacian editing.
- ``plane``: a flat square patch, border fixed, the centre vertex pulled up by a quarter of the width.
- ``sphere``: a unit icosphere, the bottom cap fixed, the top cap pulled up and sideways.
- ``bumpy``: a square patch with Gaussian bumps, border fixed, the top of one bump dragged sideways.

``sample(name)`` builds a mesh and its handles in memory; ``sample_path(name)`` finds the files
written by ``meshes/make_samples.py`` in a source checkout, or writes them once to the user's cache,
so that an installed package (``igl-face demo``) has them too.

The files hold every coordinate rounded to ``DIGITS`` significant digits: ``exp``, ``sin`` and ``cos``
may differ in the last bit between CPUs and numpy builds, so the samples are reproducible to a stated
tolerance, not bit for bit. Regenerated anywhere, each coordinate of a file matches the committed one
within ``TOLERANCE`` times the sample's bounding-box diagonal (``same_sample`` checks it), and the
files are usually byte-identical.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from igl_face.data import cache_dir
from igl_face.deform.handles import Handles
from igl_face.errors import IglFaceError
from igl_face.mesh import Mesh
from igl_face.mesh.transform import rigid_transform

NAMES = ("bar", "plane", "sphere", "bumpy")
DIGITS = 12
"""Significant digits of every coordinate written to the sample files."""
TOLERANCE = 1e-10
"""How far (times the bounding-box diagonal) a regenerated sample may be from the committed one."""


# ---- building blocks --------------------------------------------------------------------------
def grid(nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A ``(nx+1) x (ny+1)`` grid on ``[0,1]^2`` (z = 0): ``UV ((nx+1)(ny+1),3)``, ``F (2 nx ny,3)``, CCW."""
    u, v = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij")
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1), F


def box_surface(
    size: tuple[float, float, float], cells: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """The closed, outward-oriented triangulated surface of an axis-aligned box centred at the origin."""
    n = np.asarray(cells)
    Vs, Fs, off = [], [], 0
    for axis in range(3):
        i, j = [a for a in range(3) if a != axis]
        UV, F = grid(int(n[i]), int(n[j]))
        for side in (0, 1):
            L = np.zeros((len(UV), 3), np.int64)  # integer lattice coordinates, for exact welding
            L[:, i] = np.rint(UV[:, 0] * n[i])
            L[:, j] = np.rint(UV[:, 1] * n[j])
            L[:, axis] = side * n[axis]
            flip = (side == 0) != ((j - i) % 3 == 2)  # the (i, j) frame's normal is +axis when j follows i
            Vs.append(L)
            Fs.append((F[:, ::-1] if flip else F) + off)
            off += len(UV)
    L = np.concatenate(Vs)
    F = np.concatenate(Fs)
    uniq, inv = np.unique(L, axis=0, return_inverse=True)
    V = (uniq / n - 0.5) * np.asarray(size, float)
    return V, inv.ravel()[F]


def icosphere(subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A unit icosphere: ``10 * 4**s + 2`` vertices, outward-oriented."""
    t = (1 + 5**0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(E, axis=0, return_inverse=True)
        mid = V[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(F)
        e = inv.ravel().reshape(3, m).T + len(V)  # midpoints of edges 01, 12, 20
        V = np.concatenate([V, mid])
        a, b, c = F.T
        ab, bc, ca = e.T
        F = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1),
                            np.stack([c, ca, bc], 1), np.stack([ab, bc, ca], 1)])
    return V, F


# ---- the samples ---------------------------------------------------------------------------
def bar() -> tuple[Mesh, Handles]:
    """The 4 x 1 x 1 bar along x; left end fixed (group 0), right end (group 1) twisted 45° and bent 20°."""
    V, F = box_surface((4.0, 1.0, 1.0), (48, 12, 12))
    mesh = Mesh(V, F)
    lo, hi = np.isclose(V[:, 0], -2.0), np.isclose(V[:, 0], 2.0)
    idx = np.flatnonzero(lo | hi)
    h = Handles.at_rest(V, idx, groups=hi[idx].astype(np.int64))
    twist = rigid_transform(axis=(1, 0, 0), angle=math.radians(45), center=(2, 0, 0))
    bend = rigid_transform(axis=(0, 1, 0), angle=math.radians(20), center=(-2, 0, 0))
    return mesh, h.transformed(V, {1: bend @ twist})


def plane() -> tuple[Mesh, Handles]:
    """A 2 x 2 patch on z = 0; its border fixed (group 0), the centre (group 1) pulled up by 0.5."""
    UV, F = grid(30, 30)
    V = UV * [2.0, 2.0, 0.0] - [1.0, 1.0, 0.0]
    mesh = Mesh(V, F)
    border = np.flatnonzero(np.isclose(np.abs(V[:, :2]).max(axis=1), 1.0))
    centre = int(np.argmin(np.linalg.norm(V, axis=1)))
    idx = np.concatenate([border, [centre]])
    h = Handles.at_rest(V, idx, groups=(idx == centre).astype(np.int64))
    return mesh, h.transformed(V, {1: rigid_transform(translation=(0, 0, 0.5))})


def sphere() -> tuple[Mesh, Handles]:
    """The unit icosphere (642 vertices); bottom cap fixed (group 0), top cap (group 1) pulled aside."""
    V, F = icosphere(3)
    mesh = Mesh(V, F)
    bottom, top = V[:, 2] < -0.85, V[:, 2] > 0.85
    idx = np.flatnonzero(bottom | top)
    h = Handles.at_rest(V, idx, groups=top[idx].astype(np.int64))
    return mesh, h.transformed(V, {1: rigid_transform(translation=(0.3, 0, 0.4))})


def bumpy() -> tuple[Mesh, Handles]:
    """A 2 x 2 patch with four Gaussian bumps; border fixed (group 0), one bump top (group 1) dragged."""
    UV, F = grid(40, 40)
    V = UV * [2.0, 2.0, 0.0] - [1.0, 1.0, 0.0]
    centres = np.array([[-0.4, -0.4, 0.3], [0.45, -0.35, 0.2], [-0.35, 0.4, 0.25], [0.4, 0.45, 0.35]])
    for cx, cy, hgt in centres:
        V[:, 2] += hgt * np.exp(-((V[:, 0] - cx) ** 2 + (V[:, 1] - cy) ** 2) / (2 * 0.15**2))
    mesh = Mesh(V, F)
    border = np.flatnonzero(np.isclose(np.abs(V[:, :2]).max(axis=1), 1.0))
    top = np.flatnonzero(np.linalg.norm(V[:, :2] - centres[3, :2], axis=1) < 0.08)
    idx = np.concatenate([border, top])
    h = Handles.at_rest(V, idx, groups=np.r_[np.zeros(len(border)), np.ones(len(top))].astype(np.int64))
    return mesh, h.transformed(V, {1: rigid_transform(translation=(-0.25, -0.15, 0.1))})


GENERATORS: dict[str, Callable[[], tuple[Mesh, Handles]]] = {
    "bar": bar, "plane": plane, "sphere": sphere, "bumpy": bumpy,
}


def sample(name: str) -> tuple[Mesh, Handles]:
    """The sample mesh ``name`` (one of ``NAMES``) and its handles, built in memory."""
    if name not in GENERATORS:
        raise IglFaceError(f"no sample named {name!r}; samples are {', '.join(NAMES)}")
    return GENERATORS[name]()


def round_significant(X: np.ndarray, digits: int = DIGITS) -> np.ndarray:
    """``X`` (any shape, float64) with each entry rounded to ``digits`` significant decimal digits.

    The result's shortest round-trip decimals have at most ``digits`` digits, so a text file written
    from it does not carry the last-bit noise of the computation that produced ``X``.
    """
    X = np.asarray(X, dtype=np.float64)
    return np.array([float(f"{x:.{digits}g}") for x in X.ravel()], dtype=np.float64).reshape(X.shape)


def rounded(name: str) -> tuple[Mesh, Handles]:
    """The sample ``name`` as its files hold it: vertices and targets rounded to ``DIGITS`` digits."""
    mesh, handles = sample(name)
    targets = round_significant(handles.targets)
    return Mesh(round_significant(mesh.V), mesh.F), replace(handles, targets=targets)


def _split_json(doc: object, path: str = "") -> tuple[list[tuple[str, object]], list[float]]:
    """A JSON document's non-float leaves (with their paths, structure included) and its float leaves."""
    exact: list[tuple[str, object]] = []
    floats: list[float] = []
    if isinstance(doc, dict):
        exact.append((path, tuple(sorted(doc))))
        for k in sorted(doc):
            e, f = _split_json(doc[k], f"{path}/{k}")
            exact += e
            floats += f
    elif isinstance(doc, list):
        exact.append((path, len(doc)))
        for i, v in enumerate(doc):
            e, f = _split_json(v, f"{path}/{i}")
            exact += e
            floats += f
    elif isinstance(doc, float):
        floats.append(doc)
    else:
        exact.append((path, doc))
    return exact, floats


def same_sample(path_a: str | os.PathLike[str], path_b: str | os.PathLike[str]) -> str | None:
    """``None`` when two sample files (both ``.obj`` or both handle ``.json``) hold the same sample,
    else what differs, in one line.

    Same means: the same faces (OBJ) or the same JSON structure, integers and strings (handles:
    vertex indices, groups), and every coordinate within ``TOLERANCE`` times the bounding-box
    diagonal of the file's points (at least 1).
    """
    import json

    from igl_face.mesh import io as meshio

    a, b = Path(path_a), Path(path_b)
    if a.suffix.lower() == ".obj":
        (Xa, Fa), (Xb, Fb) = meshio.read(a), meshio.read(b)
        if not np.array_equal(Fa, Fb):
            return f"the faces differ ({len(Fa)} against {len(Fb)})"
    else:
        (ea, fa), (eb, fb) = (_split_json(json.loads(p.read_text(encoding="utf-8"))) for p in (a, b))
        if ea != eb:
            where = next((x[0] for x, y in zip(ea, eb, strict=False) if x != y), "the end")
            return f"the JSON differs at {where or '/'} beyond its coordinates"
        cols = 3 if len(fa) % 3 == 0 else 1  # handle files: the floats are (k,3) targets
        Xa, Xb = np.reshape(fa, (-1, cols)), np.reshape(fb, (-1, cols))
    if Xa.shape != Xb.shape:
        return f"{len(Xa)} points against {len(Xb)}"
    if not len(Xa):
        return None
    diag = float(np.linalg.norm(Xa.max(axis=0) - Xa.min(axis=0)))
    dev = float(np.abs(Xa - Xb).max())
    if not dev <= TOLERANCE * max(diag, 1.0):
        return f"a coordinate moved by {dev:.3g} (tolerance {TOLERANCE:g} x diagonal {diag:.3g})"
    return None


def write_samples(folder: str | os.PathLike[str]) -> list[Path]:
    """Write ``NAME.obj`` and ``NAME-handles.json`` for every sample into ``folder``; the paths written.

    Coordinates are rounded to ``DIGITS`` significant digits (see the module's docstring).
    """
    from igl_face.deform import handles_io
    from igl_face.mesh import io as meshio

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in NAMES:
        mesh, handles = rounded(name)
        meshio.write(out / f"{name}.obj", mesh.V, mesh.F)
        handles_io.write(out / f"{name}-handles.json", handles)
        paths += [out / f"{name}.obj", out / f"{name}-handles.json"]
    return paths


def samples_dir() -> Path:
    """The folder holding the sample files: the checkout's ``meshes/``, else a cache folder (written once)."""
    checkout = Path(__file__).resolve().parents[2] / "meshes"  # igl_face/mesh/samples.py -> meshes/
    if all((checkout / f"{n}.obj").is_file() and (checkout / f"{n}-handles.json").is_file() for n in NAMES):
        return checkout
    cache = cache_dir() / "samples"
    if not all((cache / f"{n}.obj").is_file() and (cache / f"{n}-handles.json").is_file() for n in NAMES):
        try:
            write_samples(cache)
        except OSError as exc:
            raise IglFaceError(f"cannot write the sample meshes to {cache}: {exc}") from None
    return cache


def sample_path(name: str, what: str = "mesh") -> Path:
    """The file of sample ``name``: its mesh (``what="mesh"``, OBJ) or its handles (``"handles"``, JSON)."""
    if name not in GENERATORS:
        raise IglFaceError(f"no sample named {name!r}; samples are {', '.join(NAMES)}")
    if what not in ("mesh", "handles"):
        raise IglFaceError(f"what must be 'mesh' or 'handles', got {what!r}")
    return samples_dir() / (f"{name}.obj" if what == "mesh" else f"{name}-handles.json")
