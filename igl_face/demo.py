"""``igl-face demo``: a tour of the toolkit on its own sample meshes, writing every result to a folder.

The demo is a list of steps, ``STEPS``; each is a function of a ``DemoContext`` that writes files into
``ctx.out``, returns their paths and reports one line through ``ctx.log``. A step that lacks what it
needs (the shared data, an optional mesh) raises ``SkipStep`` with the reason, which is printed, and
the demo goes on. A step is added with ``demo_step``::

    @demo_step("deform", after="simplify")
    def _deform(ctx: DemoContext) -> list[Path]: ...
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.errors import IglFaceError


class SkipStep(Exception):
    """Raised by a demo step that cannot run here; the message says why."""


@dataclass
class DemoContext:
    """What the steps share: the output folder, a one-line logger and results of earlier steps."""

    out: Path
    log: Callable[[str], None] = print
    state: dict[str, Any] = field(default_factory=dict)


Step = Callable[[DemoContext], list[Path]]
STEPS: list[tuple[str, Step]] = []


def demo_step(name: str, *, after: str | None = None) -> Callable[[Step], Step]:
    """Register a demo step (at the end, or right after the step named ``after``)."""

    def deco(fn: Step) -> Step:
        names = [n for n, _ in STEPS]
        if name in names:
            STEPS.pop(names.index(name))
            names.remove(name)
        pos = names.index(after) + 1 if after in names else len(STEPS)
        STEPS.insert(pos, (name, fn))
        return fn

    return deco


def run_demo(
    out_dir: str | os.PathLike[str] = "igl-face-demo",
    *,
    steps: list[str] | None = None,
    log: Callable[[str], None] = print,
) -> list[Path]:
    """Run the demo steps (all, or those named in ``steps``) and return every path written."""
    known = [n for n, _ in STEPS]
    if steps is not None:
        unknown = [s for s in steps if s not in known]
        if unknown:
            raise IglFaceError(f"unknown demo step(s) {', '.join(unknown)}; steps are {', '.join(known)}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise IglFaceError(f"cannot create the demo folder {out}: {exc.strerror or exc}") from None
    ctx = DemoContext(out, log)
    written: list[Path] = []
    for name, fn in list(STEPS):
        if steps is not None and name not in steps:
            continue
        try:
            paths = fn(ctx)
        except SkipStep as why:
            log(f"[{name}] skipped: {why}")
            continue
        written += paths
    return written


def _rel(ctx: DemoContext, p: Path) -> str:
    try:
        return str(p.relative_to(ctx.out))
    except ValueError:
        return str(p)


# ---- steps ------------------------------------------------------------------------------------
@demo_step("samples")
def _samples(ctx: DemoContext) -> list[Path]:
    from igl_face.mesh.samples import write_samples

    paths = write_samples(ctx.out / "samples")
    folder = _rel(ctx, paths[0].parent)
    ctx.log(f"[samples] wrote {len(paths) // 2} sample meshes with their handle drags to {folder}/")
    return paths


def damaged_bumpy() -> tuple[np.ndarray, np.ndarray]:
    """The bumpy sample with known damage: a duplicated vertex and face, a null face, a stray vertex,
    a hole (two faces removed) and a floating triangle."""
    from igl_face.mesh.samples import sample

    mesh, _ = sample("bumpy")
    V, F = np.array(mesh.V), np.array(mesh.F)
    n = len(V)
    centre = int(np.argmin(np.linalg.norm(V[:, :2], axis=1)))
    ring = np.flatnonzero((centre == F).any(axis=1))
    F = np.delete(F, ring[:2], axis=0)
    V = np.concatenate([V, V[[5]], [[3.0, 3.0, 3.0]], [[0, 0, 2.0], [0.01, 0, 2.0], [0, 0.01, 2.0]]])
    F[F == 5] = n  # vertex 5 now has an unconnected twin at the same place
    F = np.concatenate([F, F[:1], [[7, 7, 8]], [[n + 2, n + 3, n + 4]]])
    return V, F


@demo_step("clean")
def _clean(ctx: DemoContext) -> list[Path]:
    from igl_face.mesh import Mesh
    from igl_face.mesh import io as meshio
    from igl_face.mesh.cleanup import clean_mesh

    V, F = damaged_bumpy()
    damaged = ctx.out / "bumpy-damaged.obj"
    meshio.write(damaged, V, F)
    result = clean_mesh(Mesh(V, F), close_holes=20, min_component_faces=10)
    cleaned = ctx.out / "bumpy-cleaned.obj"
    meshio.write(cleaned, result.mesh.V, result.mesh.F)
    b, a = result.before, result.after
    ctx.log(
        f"[clean] {_rel(ctx, damaged)} -> {_rel(ctx, cleaned)}: vertices {b['n_vertices']}->"
        f"{a['n_vertices']}, faces {b['n_faces']}->{a['n_faces']}, boundary loops {b['boundary_loops']}->"
        f"{a['boundary_loops']}, components {b['components']}->{a['components']}"
    )
    return [damaged, cleaned]


@demo_step("simplify")
def _simplify(ctx: DemoContext) -> list[Path]:
    from igl_face.deform import handles_io
    from igl_face.mesh import io as meshio
    from igl_face.mesh.cleanup import carry_handles
    from igl_face.mesh.samples import sample
    from igl_face.mesh.simplify import simplify_mesh

    mesh, handles = sample("bar")
    result = simplify_mesh(mesh, ratio=0.25)
    coarse = ctx.out / "bar-coarse.obj"
    meshio.write(coarse, result.mesh.V, result.mesh.F)
    carried = carry_handles(handles, result.vertex_map, merge="first")
    hpath = ctx.out / "bar-coarse-handles.json"
    handles_io.write(hpath, carried)
    ctx.log(
        f"[simplify] bar {mesh.n_faces} -> {result.mesh.n_faces} faces: {_rel(ctx, coarse)}, "
        f"{handles.k} handles carried to {carried.k} in {_rel(ctx, hpath)}"
    )
    return [coarse, hpath]


def pymeshlab_bunny() -> Path | None:
    """The Stanford bunny that pymeshlab ships with its tests, if it is installed with them."""
    try:
        import pymeshlab
    except ImportError:
        return None
    p = Path(pymeshlab.__file__).resolve().parent / "tests" / "sample_meshes" / "bunny.obj"
    return p if p.is_file() else None


@demo_step("bunny")
def _bunny(ctx: DemoContext) -> list[Path]:
    from igl_face.mesh import io as meshio
    from igl_face.mesh import load_mesh
    from igl_face.mesh.cleanup import clean_mesh
    from igl_face.mesh.simplify import simplify_mesh

    src = pymeshlab_bunny()
    if src is None:
        raise SkipStep("pymeshlab's sample bunny (pymeshlab/tests/sample_meshes/bunny.obj) is not installed")
    mesh = load_mesh(src)
    clean = clean_mesh(mesh, summarize=False).mesh
    coarse = simplify_mesh(clean, target_faces=5000).mesh
    out = ctx.out / "bunny-5k.ply"
    meshio.write(out, coarse.V, coarse.F)
    ctx.log(f"[bunny] pymeshlab's bunny {mesh.n_faces} faces, cleaned and decimated to {coarse.n_faces}: "
            f"{_rel(ctx, out)}")
    return [out]


@demo_step("face-scan")
def _face_scan(ctx: DemoContext) -> list[Path]:
    from igl_face.data import find
    from igl_face.mesh import io as meshio
    from igl_face.mesh import load_mesh
    from igl_face.mesh.cleanup import clean_mesh
    from igl_face.mesh.simplify import simplify_mesh

    src = find("meshes/face.obj")
    if src is None:
        raise SkipStep("meshes/face.obj is not in the data folder (set IGL_FACE_DATA)")
    mesh = load_mesh(src)
    result = clean_mesh(mesh)
    coarse = simplify_mesh(result.mesh, ratio=0.2, preserve_border=True).mesh
    out = ctx.out / "face-scan-20pct.ply"
    meshio.write(out, coarse.V, coarse.F)
    ctx.log(f"[face-scan] the shared face scan, cleaned ({result.report()['removed_vertices']} vertices "
            f"removed) and decimated {mesh.n_faces} -> {coarse.n_faces} faces: {_rel(ctx, out)}")
    return [out]


@demo_step("compare")
def _compare(ctx: DemoContext) -> list[Path]:
    """Every registered deformer on the bar's bend-and-twist drag, side by side."""
    from igl_face.deform.compare import compare
    from igl_face.mesh.samples import sample

    mesh, handles = sample("bar")
    report = compare(mesh, handles, case="bar: one end fixed, the other twisted 45 and bent 20 degrees")
    paths = list(report.write(ctx.out / "compare-bar").values())
    rows = ", ".join(
        f"{n} {r.metrics['solve_seconds'] * 1e3:.1f} ms" for n, r in report.results.items()
    )
    ctx.log(f"[compare] bar ({mesh.n_vertices} vertices): solve {rows}; "
            f"skipped {', '.join(report.skipped) or 'none'} -> {_rel(ctx, paths[0].parent)}/")
    return paths


@demo_step("fit")
def _fit(ctx: DemoContext) -> list[Path]:
    """The face model fitted to a photo's landmarks: mesh, parameters and an overlay picture."""
    import json

    from igl_face.data import find
    from igl_face.files import write_text
    from igl_face.fitting.api import fit
    from igl_face.fitting.landmarks import load_landmarks
    from igl_face.fitting.model_io import load_model
    from igl_face.image import image_size, read_image, write_image
    from igl_face.image.overlay import draw_fit
    from igl_face.mesh import save_mesh

    photo, pts = find("faces/image_0010.png"), find("faces/image_0010.pts")
    try:
        model = load_model("sfm")
    except IglFaceError as exc:
        raise SkipStep(str(exc)) from None
    if photo is None or pts is None:
        raise SkipStep("faces/image_0010.png and .pts are not in the data folder (set IGL_FACE_DATA)")
    img = read_image(photo)
    result = fit(load_landmarks(pts), image_size(img), model=model)
    out = ctx.out / "fit-image_0010"
    out.mkdir(exist_ok=True)
    paths = [out / "mesh.obj", out / "fit.json", out / "overlay.png"]
    save_mesh(result.mesh, paths[0])
    write_text(paths[1], json.dumps(result.to_dict(), indent=1))
    write_image(paths[2], draw_fit(img, result))
    ctx.state["fit"] = result
    ctx.log(f"[fit] image_0010: {result.iterations} iterations, "
            f"rms residual {result.rms_residual_px:.2f} px, "
            f"{result.timings['total'] * 1e3:.1f} ms -> {_rel(ctx, out)}/")
    return paths


@demo_step("face-ik")
def _face_ik(ctx: DemoContext) -> list[Path]:
    """Every deformer, Face IK included, on a smile dragged on the model's mean face."""
    from igl_face.deform.compare import compare, model_face_setup

    try:
        mesh, handles = model_face_setup("sfm")
    except IglFaceError as exc:
        raise SkipStep(str(exc)) from None
    report = compare(mesh, handles, case="model face: ten landmark handles, a smile")
    paths = list(report.write(ctx.out / "compare-face").values())
    ik = report.results.get("face-ik")
    extra = f"; face-ik solve {ik.metrics['solve_seconds'] * 1e3:.2f} ms" if ik else ""
    ctx.log(f"[face-ik] model face ({mesh.n_vertices} vertices), {len(report.results)} methods{extra} "
            f"-> {_rel(ctx, paths[0].parent)}/")
    return paths
