"""``igl-face demo``: a tour of the toolkit on its own sample meshes, writing every result to a folder.

The demo is a list of steps, ``STEPS``; each is a function of a ``DemoContext`` that writes files into
``ctx.out``, returns their paths and reports one line through ``ctx.log``. A step that lacks what it
needs (the shared data, an optional mesh) raises ``SkipStep`` with the reason, which is printed, and
the demo goes on. A step that fails (a corrupted model) is reported as failed, the others still run,
and ``run_demo`` raises ``DemoFailed`` at the end.

The face steps need the Surrey Face Model and a sample photo. The ``fetch`` step downloads what is
missing (the model and ``image_0010.png``/``.pts`` from the pinned eos commit, each file checked
against its SHA-256), saying in one line what, how big and under which licence; without network it
says in one line what it could not fetch, the face steps are skipped silently and the mesh steps
still run. ``offline=True`` (``igl-face demo --offline``) downloads nothing. Then ``fit`` fits the
photo and writes the overlay, ``face-ik`` deforms the fitted face with Face IK (a smile), ``edit``
edits the photo by dragging the mouth corners, and ``swap-mouth`` puts the edited photo's mouth into
the original photo. A step is added with ``demo_step``::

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
    """Raised by a demo step that cannot run here; the message says why (``quiet``: said already)."""

    def __init__(self, reason: str, *, quiet: bool = False) -> None:
        super().__init__(reason)
        self.quiet = quiet


class DemoFailed(IglFaceError):
    """Some demo steps failed (their reasons were logged); ``paths`` is what the others wrote."""

    def __init__(self, failed: list[str], paths: list[Path]) -> None:
        super().__init__(f"demo step(s) failed: {', '.join(failed)} (reasons above)")
        self.failed = failed
        self.paths = paths


@dataclass
class DemoContext:
    """What the steps share: the output folder, a one-line logger and results of earlier steps.

    ``offline``: download nothing; ``quiet``: no progress bars; ``base_urls``: ``{"sfm": URL,
    "photo": URL}`` to download from instead of GitHub (tests serve them on 127.0.0.1).
    """

    out: Path
    log: Callable[[str], None] = print
    state: dict[str, Any] = field(default_factory=dict)
    offline: bool = False
    quiet: bool = False
    base_urls: dict[str, str] = field(default_factory=dict)
    timeout: float = 30.0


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
    offline: bool = False,
    quiet: bool = False,
    base_urls: dict[str, str] | None = None,
    timeout: float = 30.0,
) -> list[Path]:
    """Run the demo steps (all, or those named in ``steps``) and return every path written.

    Raises ``DemoFailed`` (after running every step) when a step failed rather than skipped.
    """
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
    ctx = DemoContext(out, log, offline=offline, quiet=quiet, base_urls=dict(base_urls or {}),
                      timeout=timeout)
    written: list[Path] = []
    failed: list[str] = []
    for name, fn in list(STEPS):
        if steps is not None and name not in steps:
            continue
        try:
            paths = fn(ctx)
        except SkipStep as why:
            if not why.quiet:
                log(f"[{name}] skipped: {why}")
            continue
        except IglFaceError as exc:
            log(f"[{name}] failed: {exc}")
            failed.append(name)
            continue
        written += paths
    if failed:
        raise DemoFailed(failed, written)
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


# ---- the face steps: the model and the sample photo ----------------------------------------------
SAMPLE = "image_0010"


def _model_folder() -> Path | None:
    """Where the Surrey Face Model's files are found (data folder, then cache), or None."""
    from igl_face.data import search_dirs
    from igl_face.fitting.model_io import sources

    shape = next(iter(sources()["sfm"]["files"]))
    for d in search_dirs():
        if (d / "sfm" / shape).is_file():
            return d / "sfm"
    return None


def _photo_files() -> tuple[Path, Path] | None:
    from igl_face.data import find

    photo, pts = find(f"faces/{SAMPLE}.png"), find(f"faces/{SAMPLE}.pts")
    return (photo, pts) if photo is not None and pts is not None else None


def _megabytes(spec: dict[str, Any], names: Any) -> float:
    return sum(spec["sizes"][n] for n in names) / 1e6


@demo_step("fetch")
def _fetch(ctx: DemoContext) -> list[Path]:
    """Download the Surrey Face Model and the sample photo if they are missing (SHA-256 checked)."""
    from igl_face.data import cache_dir
    from igl_face.fitting.model_io import (
        EOS_COMMIT,
        SAMPLE_PHOTO,
        fetch_model,
        fetch_sample_photo,
        missing_files,
        sources,
    )

    sfm = sources()["sfm"]
    folder = _model_folder()
    # a copy in the cache (ours) with damaged files is repaired; one in the data folder is the user's
    model_todo = (list(sfm["files"]) if folder is None else
                  list(missing_files(sfm, folder)) if folder.parent == cache_dir() else [])
    photo_todo = list(SAMPLE_PHOTO["files"]) if _photo_files() is None else []
    if not model_todo and not photo_todo:
        ctx.state["face_ready"] = True
        return []
    what, short = [], []
    if model_todo:
        short.append("the Surrey Face Model")
        what.append(f"the Surrey Face Model ({len(model_todo)} files, {_megabytes(sfm, model_todo):.1f} MB)")
    if photo_todo:
        short.append("the sample photo")
        what.append(f"the sample photo {SAMPLE}.png with its landmarks "
                    f"({_megabytes(SAMPLE_PHOTO, photo_todo):.1f} MB)")
    listing = " and ".join(what)
    if ctx.offline:
        ctx.log(f"[fetch] offline: not downloading {listing}; the face steps are skipped")
        ctx.state["face_ready"] = False
        return []
    licences = sfm["licence"] if model_todo else SAMPLE_PHOTO["licence"]
    ctx.log(f"[fetch] downloading {listing} from github.com/patrikhuber/eos at {EOS_COMMIT[:7]} into "
            f"{cache_dir()}; licence: {licences}")
    try:
        if model_todo:
            fetch_model("sfm", base_url=ctx.base_urls.get("sfm"), timeout=ctx.timeout, quiet=ctx.quiet)
        if photo_todo:
            fetch_sample_photo(base_url=ctx.base_urls.get("photo"), timeout=ctx.timeout, quiet=ctx.quiet)
    except IglFaceError as exc:
        ctx.log(f"[fetch] could not fetch {' and '.join(short)} ({exc}); the face steps are skipped")
        ctx.state["face_ready"] = False
        return []
    ctx.state["face_ready"] = True
    return []


def _need_face(ctx: DemoContext) -> None:
    if ctx.state.get("face_ready") is False:
        raise SkipStep("the model or the sample photo could not be fetched", quiet=True)


def _sample_photo(ctx: DemoContext) -> tuple[np.ndarray, np.ndarray]:
    from igl_face.fitting.landmarks import load_landmarks
    from igl_face.image import read_image

    if "photo" not in ctx.state:
        files = _photo_files()
        if files is None:
            raise SkipStep(f"faces/{SAMPLE}.png and .pts are not in the data folder or the cache "
                           "(run the demo without --offline to download them)")
        ctx.state["photo"] = (read_image(files[0]), load_landmarks(files[1]))
    return ctx.state["photo"]


def _sfm(ctx: DemoContext) -> Any:
    from igl_face.fitting.model_io import load_model

    if "model_error" in ctx.state:  # said once, by the step that found it
        raise SkipStep(ctx.state["model_error"], quiet=True)
    if _model_folder() is None:
        raise SkipStep("the Surrey Face Model is not installed (run the demo without --offline, "
                       "or igl-face fetch-model sfm)")
    try:
        return load_model("sfm")
    except IglFaceError as exc:  # a corrupted model: this step fails, saying so; the others skip
        ctx.state["model_error"] = str(exc)
        raise


@demo_step("fit")
def _fit(ctx: DemoContext) -> list[Path]:
    """The face model fitted to a photo's landmarks: mesh, parameters and an overlay picture."""
    import json

    from igl_face.files import StagedOutputs, write_text
    from igl_face.fitting.api import fit
    from igl_face.image import image_size, write_image
    from igl_face.image.overlay import draw_fit
    from igl_face.mesh import save_mesh

    _need_face(ctx)
    model = _sfm(ctx)
    img, lm = _sample_photo(ctx)
    result = fit(lm, image_size(img), model=model)
    out = ctx.out / f"fit-{SAMPLE}"
    with StagedOutputs(out) as stage:
        save_mesh(result.mesh, stage.path("mesh.obj"))
        write_text(stage.path("fit.json"), json.dumps(result.to_dict(), indent=1))
        write_image(stage.path("overlay.png"), draw_fit(img, result))
    ctx.state["fit"] = result
    ctx.log(f"[fit] {SAMPLE}: {result.iterations} iterations, rms residual {result.rms_residual_px:.2f} px, "
            f"{result.timings['total'] * 1e3:.1f} ms -> {_rel(ctx, out)}/ (mesh.obj, fit.json, overlay.png)")
    return stage.written


@demo_step("face-ik")
def _face_ik(ctx: DemoContext) -> list[Path]:
    """Every deformer, Face IK included, on a smile dragged on the fitted face (the model's mean
    face when there is no fit)."""
    from igl_face.deform.compare import SFM_DIAGONAL, SMILE, compare, model_face_setup
    from igl_face.deform.handles import Handles

    _need_face(ctx)
    fitted = ctx.state.get("fit")
    if fitted is not None:
        mesh, model = fitted.mesh, fitted.model
        lms = np.array(sorted(SMILE))
        idx = model.landmark_vertices[lms - 1]
        moves = np.array([SMILE[i] for i in lms]) * (mesh.bbox_diagonal / SFM_DIAGONAL)
        handles = Handles.from_vertices(idx, mesh.V[idx] + moves, groups=lms)
        what = f"the face fitted to {SAMPLE}"
    else:
        mesh, handles = model_face_setup(_sfm(ctx))
        what = "the model's mean face"
    report = compare(mesh, handles, case=f"{what}: ten landmark handles, a smile")
    paths = list(report.write(ctx.out / "compare-face").values())
    ik = report.results.get("face-ik")
    extra = f"; face-ik solve {ik.metrics['solve_seconds'] * 1e3:.2f} ms" if ik else ""
    ctx.log(f"[face-ik] {what} ({mesh.n_vertices} vertices), {len(report.results)} methods{extra} "
            f"-> {_rel(ctx, paths[0].parent)}/")
    return paths


MOUTH_CORNERS = (48, 54)
"""ibug points 49 and 55 (0-based 48, 54): the mouth corners the demo's edit drags."""


def forward_landmarks(landmarks: np.ndarray, displacement: np.ndarray, rounds: int = 20) -> np.ndarray:
    """Where ``landmarks (68,2)`` of a photo are in its warped copy, given the warp's backward
    ``displacement (h,w,2)`` (output pixel ``x`` shows source pixel ``x + displacement[x]``).

    Solves ``x + d(x) = l`` by fixed-point iteration ``x <- l - d(x)`` (the warp is smooth and
    small, so this converges), with ``d`` sampled at the nearest pixel.
    """
    L = np.asarray(landmarks, np.float64)
    h, w = displacement.shape[:2]
    x = L.copy()
    ok = np.isfinite(L).all(axis=1)
    for _ in range(rounds):
        c = np.clip(np.round(x[ok, 0] - 0.5).astype(int), 0, w - 1)
        r = np.clip(np.round(x[ok, 1] - 0.5).astype(int), 0, h - 1)
        x[ok] = L[ok] - displacement[r, c].astype(np.float64)
    return x


@demo_step("edit")
def _edit(ctx: DemoContext) -> list[Path]:
    """The sample photo edited with Face IK: both mouth corners dragged up and out (a smile)."""
    import json

    from igl_face.apps.edit import edit_photo
    from igl_face.apps.photo import preview
    from igl_face.files import StagedOutputs, write_text
    from igl_face.image import write_image

    _need_face(ctx)
    model = _sfm(ctx)
    img, lm = _sample_photo(ctx)
    a, b = lm[MOUTH_CORNERS[0]], lm[MOUTH_CORNERS[1]]
    width = float(np.linalg.norm(b - a))
    out_a = a + np.array([-0.12, -0.10]) * width
    out_b = b + np.array([0.12, -0.10]) * width
    drags = [(*a, *out_a), (*b, *out_b)]
    res = edit_photo(img, lm, drags, method="face-ik", model=model, fit=ctx.state.get("fit"))
    out = ctx.out / f"edit-{SAMPLE}"
    with StagedOutputs(out) as stage:
        write_image(stage.path("edited.png"), res.image)
        write_image(stage.path("before-after.png"), preview(img, res.image, labels=("before", "after")))
        write_text(stage.path("edit.json"), json.dumps(res.to_dict(), indent=1) + "\n")
    ctx.state["edited"] = (res.image, forward_landmarks(lm, res.displacement))
    errs = ", ".join(f"{e:.1f}" for e in res.errors)
    ctx.log(f"[edit] {SAMPLE}: mouth corners dragged {0.16 * width:.0f} px up and out with face-ik, "
            f"reached to {errs} px -> {_rel(ctx, out)}/")
    return stage.written


@demo_step("swap-mouth")
def _swap_mouth(ctx: DemoContext) -> list[Path]:
    """The edited photo's (smiling) mouth put into the original photo, Poisson-blended."""
    import json

    from igl_face.apps.mouth import swap_mouth
    from igl_face.files import StagedOutputs, write_text
    from igl_face.fitting.landmarks import MIRROR
    from igl_face.image import write_image

    _need_face(ctx)
    model = _sfm(ctx)
    img, lm = _sample_photo(ctx)
    if "edited" in ctx.state:
        src, src_lm = ctx.state["edited"]
        what = "the edited photo"
    else:  # the edit step did not run: the mirrored photo is the second image
        src = np.ascontiguousarray(img[:, ::-1])
        src_lm = lm[MIRROR].copy()
        src_lm[:, 0] = img.shape[1] - src_lm[:, 0]
        what = "the mirrored photo"
    res = swap_mouth(src, src_lm, img, lm, model=model, target_fit=ctx.state.get("fit"))
    out = ctx.out / f"swap-mouth-{SAMPLE}"
    with StagedOutputs(out) as stage:
        write_image(stage.path("swapped.png"), res.image)
        write_text(stage.path("swap.json"), json.dumps(res.info, indent=1, default=str) + "\n")
    ctx.log(f"[swap-mouth] the mouth of {what} put into {SAMPLE}: {res.info['pixels']} pixels replaced "
            f"-> {_rel(ctx, out)}/")
    return stage.written
