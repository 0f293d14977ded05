"""Run every registered deformer on the same case and compare them.

``compare(mesh, handles)`` prepares and solves each deformer in the registry (or the ones named),
skipping, with the reason, those that cannot apply (a method that needs a morphable-model
instance on a plain mesh, surface-point or soft handles for a method that does not declare them,
a ``DeformError`` from ``prepare``). For each method it records::

    prepare_seconds, solve_seconds          wall-clock, after a warm-up on a tiny mesh (so that JIT
                                            compilation is not counted); solve: the fastest of up to 5
    handle_error, handle_error_relative     max_i |points_i(V) - target_i|, and / bbox diagonal
    arap_energy, dirichlet_energy           arap.arap_energy / dirichlet_energy of V0 -> V
    area_change, max_displacement           metrics.area_change / max_displacement

``write_report(report, out_dir)`` writes ``report.json`` (those numbers, the parameters and
small diagnostics of each method, and the skipped methods with their reasons), ``report.md``
(the same as a table) and ``report.png`` (every result side by side, shaded and coloured by
displacement; ``igl_face.deform.render``), each atomically.

``libigl_setup("knight")`` and ``libigl_setup("bust")`` give the libigl tutorial cases from the
shared data: the ARAP tutorial (405) with its knight and selection, each group moved as the
tutorial's animation moves it at ``anim_t = 0.5``, and the biharmonic tutorial (401) with the
bust of Max, group 1 moved by (0, -50, 0) and the other handle groups by (0, 0, -25).
``model_face_setup(model)`` gives a model's mean face with ten landmark handles and a smile
(``SMILE``), the case on which Face IK applies.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.deform import arap, metrics
from igl_face.deform.handles import Handles
from igl_face.errors import DeformError, HandleError, IglFaceError, MeshError, PluginError
from igl_face.files import refuse_overwrite, write_text
from igl_face.jsonable import jsonable
from igl_face.mesh import Mesh
from igl_face.registry import registry

METRICS = (
    "prepare_seconds",
    "solve_seconds",
    "handle_error",
    "handle_error_relative",
    "arap_energy",
    "dirichlet_energy",
    "area_change",
    "max_displacement",
)
"""The numbers recorded for every method that ran, in report order."""

REPORT_FILES = ("report.json", "report.md", "report.png")


@dataclass
class MethodResult:
    """One deformer's result on the case: the vertices, the metrics and its diagnostics."""

    name: str
    params: dict[str, Any]
    capabilities: list[str]
    V: np.ndarray
    metrics: dict[str, float | None]
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"params": jsonable(self.params), "capabilities": self.capabilities,
                **{k: self.metrics.get(k) for k in METRICS}, "info": _jsonable_info(self.info)}


@dataclass
class ComparisonReport:
    """Every method's result on one case, and the methods skipped with their reasons."""

    mesh: Mesh
    handles: Handles
    targets: np.ndarray
    results: dict[str, MethodResult]
    skipped: dict[str, str]
    case: str = ""

    def to_json(self) -> dict[str, Any]:
        h = self.handles
        return {
            "case": self.case,
            "mesh": {"n_vertices": self.mesh.n_vertices, "n_faces": self.mesh.n_faces,
                     "bbox_diagonal": self.mesh.bbox_diagonal,
                     "model_instance": self.mesh.instance is not None},
            "handles": {"count": h.k, "surface_points": int((~h.is_vertex).sum()),
                        "soft": not h.hard, "groups": sorted({int(g) for g in h.groups})},
            "metrics": list(METRICS),
            "methods": {n: r.to_json() for n, r in self.results.items()},
            "skipped": dict(self.skipped),
        }

    def to_markdown(self) -> str:
        return report_markdown(self)

    def write(self, out_dir: str | os.PathLike[str], *, inputs: Sequence[str | os.PathLike[str]] = (),
              max_faces: int = 8000, view: str | None = None) -> dict[str, Path]:
        """``write_report(self, out_dir, ...)``."""
        return write_report(self, out_dir, inputs=inputs, max_faces=max_faces, view=view)


def compare(
    mesh: Mesh,
    handles: Handles,
    *,
    methods: Sequence[str] | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    targets: np.ndarray | None = None,
    case: str = "",
) -> ComparisonReport:
    """Run deformers on ``mesh`` with ``handles`` and measure each result.

    Parameters
    ----------
    mesh : the rest mesh (a model instance if Face IK should apply)
    handles : the handles; ``targets (k,3)`` overrides ``handles.targets``
    methods : deformer names (default: every registered deformer); an unknown name is a ``PluginError``
    params : ``{method: {parameter: value}}`` for the methods' constructors
    case : a label for the report

    Returns
    -------
    A ``ComparisonReport``; methods that cannot apply are in ``report.skipped`` with the reason.
    """
    if not isinstance(mesh, Mesh):
        raise MeshError(f"compare: mesh must be an igl_face.Mesh, got {type(mesh).__name__}")
    handles.check(mesh.n_vertices)
    t = handles.targets if targets is None else handles.check_targets(targets)
    names = list(registry.names("deformer")) if methods is None else list(methods)
    params = dict(params or {})
    unknown = sorted(set(params) - set(names))
    if unknown:
        raise PluginError(f"compare: parameters given for methods not compared: {', '.join(unknown)}")
    results: dict[str, MethodResult] = {}
    skipped: dict[str, str] = {}
    for name in names:
        cls = registry.get("deformer", name)
        reason = cannot_apply(cls.capabilities, mesh, handles)
        if reason:
            skipped[name] = reason
            continue
        try:
            deformer = registry.create("deformer", name, **dict(params.get(name, {})))
        except PluginError as exc:
            raise PluginError(f"compare: {exc}") from None
        _warm_up(deformer, "needs_model" in cls.capabilities)
        try:
            t0 = time.perf_counter()
            prepared = deformer.prepare(mesh, handles)
            t_prepare = time.perf_counter() - t0
            V, t_solve = _timed_solve(prepared, t)
        except (DeformError, HandleError) as exc:
            skipped[name] = str(exc)
            continue
        except Exception as exc:  # a broken plugin must not take the comparison down
            skipped[name] = f"failed: {type(exc).__name__}: {exc}"
            continue
        results[name] = MethodResult(
            name=name,
            params=deformer.get_params(),
            capabilities=sorted(cls.capabilities),
            V=V,
            metrics={"prepare_seconds": t_prepare, "solve_seconds": t_solve,
                     **measure(mesh, handles, t, V)},
            info=prepared.info,
        )
    return ComparisonReport(mesh, handles, np.array(t), results, skipped, case)


def measure(mesh: Mesh, handles: Handles, targets: np.ndarray, V: np.ndarray) -> dict[str, float | None]:
    """The result metrics of ``V (n,3)`` (all but the timings); ``None`` where one is undefined."""
    err = float(np.linalg.norm(handles.points(V) - targets, axis=1).max())
    diag = mesh.bbox_diagonal
    out: dict[str, float | None] = {
        "handle_error": err,
        "handle_error_relative": err / diag if diag > 0 else None,
    }
    for key, fn in (
        ("arap_energy", lambda: arap.arap_energy(mesh.V, V, mesh.F)),
        ("dirichlet_energy", lambda: metrics.dirichlet_energy(mesh.V, V, mesh.F)),
        ("area_change", lambda: metrics.area_change(mesh.V, V, mesh.F)),
        ("max_displacement", lambda: metrics.max_displacement(mesh.V, V)),
    ):
        try:
            out[key] = float(fn())
        except IglFaceError:
            out[key] = None
    return out


def cannot_apply(caps: frozenset[str], mesh: Mesh, handles: Handles) -> str:
    if "needs_model" in caps and mesh.instance is None:
        return "needs a mesh that is a morphable-model instance; this mesh is not one"
    if not handles.all_vertices and "surface_handles" not in caps:
        return "does not support surface-point handles"
    if not handles.hard and "soft_handles" not in caps:
        return "does not support soft (weighted) handles"
    return ""


def _warm_up(deformer: Any, needs_model: bool) -> None:
    """Prepare and solve a tiny case first, so that one-time costs (JIT compilation, loading
    caches) do not count against the first method timed."""
    from igl_face.fitting.model import MorphableModel

    u, v = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5), indexing="ij")
    V = np.c_[u.ravel(), v.ravel(), 0.1 * np.sin(3 * u.ravel())]
    idx = np.arange(25).reshape(5, 5)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    mesh = Mesh(V, F)
    if needs_model:
        z = np.zeros(25)
        waves = np.stack([np.c_[z, z, np.cos(k * u.ravel())].ravel() for k in (1, 2, 3)], axis=1)
        model = MorphableModel(mean=V, identity_basis=waves[:, :2], identity_std=np.ones(2),
                               expression_basis=waves[:, 2:], faces=F, landmark_vertices=np.full(68, -1),
                               contour_right=np.zeros(0, np.int64), contour_left=np.zeros(0, np.int64))
        mesh = model.mesh()
    handles = Handles.at_rest(mesh.V, [0, 24])
    with contextlib.suppress(Exception):  # the real case reports what goes wrong
        deformer.prepare(mesh, handles).solve(handles.targets + np.array([[0, 0, 0], [0, 0, 0.1]]))


def _timed_solve(prepared: Any, targets: np.ndarray) -> tuple[np.ndarray, float]:
    t0 = time.perf_counter()
    V = np.asarray(prepared.solve(targets), dtype=np.float64)
    best = time.perf_counter() - t0
    total = best
    for _ in range(4):
        if total > 0.1:
            break
        t0 = time.perf_counter()
        prepared.solve(targets)
        dt = time.perf_counter() - t0
        best, total = min(best, dt), total + dt
    if V.shape != (prepared.mesh.n_vertices, 3) or not np.isfinite(V).all():
        raise DeformError(f"solve returned {V.shape} vertices, not finite ({prepared.mesh.n_vertices},3)")
    return V, best


def report_markdown(report: ComparisonReport) -> str:
    """The report as a Markdown document with one table row per method."""
    m = report.mesh
    h = report.handles
    lines = [f"# Deformation comparison{': ' + report.case if report.case else ''}", "",
             f"Mesh: {m.n_vertices} vertices, {m.n_faces} faces, bounding-box diagonal "
             f"{m.bbox_diagonal:.4g}. Handles: {h.k} ({int((~h.is_vertex).sum())} surface points, "
             f"{'hard' if h.hard else 'soft'}).", ""]
    head = ["method", "prepare (s)", "solve (s)", "handle error", "handle error / diag", "ARAP energy",
            "Dirichlet energy", "area change", "max displacement"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in report.results.items():
        cells = [f"`{name}`"] + [format_number(r.metrics.get(k)) for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    if not report.results:
        lines.append("| (no method applied) |" + " |" * (len(head) - 1))
    if report.skipped:
        lines += ["", "Skipped:", ""]
        lines += [f"- `{n}`: {why}" for n, why in report.skipped.items()]
    lines += ["", "Times follow a warm-up on a tiny mesh (JIT compilation excluded); solve time is the "
              "fastest of up to five solves; energies are of the deformation from "
              "the rest mesh (ARAP: spokes and rims; Dirichlet: of the displacement); area change is "
              "the relative change of the total area.", ""]
    return "\n".join(lines)


def format_number(x: float | None) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.4g}"


def write_report(
    report: ComparisonReport,
    out_dir: str | os.PathLike[str],
    *,
    inputs: Sequence[str | os.PathLike[str]] = (),
    max_faces: int = 8000,
    view: str | None = None,
) -> dict[str, Path]:
    """Write ``report.json``, ``report.md`` and ``report.png`` into ``out_dir`` (created if missing).

    Refuses an ``out_dir`` that is an existing file (an input, typically) and any output that
    would replace one of ``inputs``. The picture decimates meshes with more than ``max_faces``
    faces and looks from world axis ``view`` (``"+z"``, ...; default: chosen from the mesh's
    shape, ``figures.auto_camera``). Returns ``{file name: path}``.
    """
    out = Path(out_dir).expanduser()
    if out.exists() and not out.is_dir():
        raise IglFaceError(f"output folder {os.fspath(out_dir)!r} is an existing file; refusing to use it")
    paths = {f: out / f for f in REPORT_FILES}
    for p in paths.values():
        refuse_overwrite(p, *inputs)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise IglFaceError(f"cannot create output folder {os.fspath(out_dir)!r}: {exc}") from None
    from igl_face.deform.render import axis_camera, draw_meshes

    camera = axis_camera(view) if view else None

    h = report.handles
    panels = []
    for name, r in report.results.items():
        err = r.metrics.get("handle_error_relative")
        arap = format_number(r.metrics["arap_energy"])
        panels.append((name, r.V, f"handle error {format_number(err)} of diag, ARAP {arap}"))
    panels += [(name, None, f"skipped: {why}") for name, why in report.skipped.items()]
    draw_meshes(paths["report.png"], report.mesh.V, report.mesh.F, panels,
                rest_points=h.points(report.mesh.V), targets=report.targets, groups=h.groups,
                max_faces=max_faces, camera=camera, title=report.case)
    write_text(paths["report.json"], json.dumps(report.to_json(), indent=2, allow_nan=False) + "\n")
    write_text(paths["report.md"], report.to_markdown())
    return paths


# ---- the libigl tutorial set-ups ----------------------------------------------------------
LIBIGL_SETUPS = {
    "knight": ("meshes/decimated-knight.off", "meshes/decimated-knight-selection.dmat"),
    "bust": ("meshes/decimated-max.obj", "meshes/decimated-max-selection.dmat"),
}


def libigl_group_moves(name: str, V: np.ndarray) -> dict[int, np.ndarray]:
    """``{group: (3,) translation}`` of the handle groups in libigl tutorial ``name``.

    ``"knight"``: tutorial 405 (ARAP) at ``anim_t = 0.5``, with ``mid`` the bounding-box centre:
    group 0 by ``r0 (sin(pi/2), -(1 + cos(3pi/2)), 0)``, ``r0 = mid_x / 4``; group 1 by
    ``r1 (0, 1 + cos(1.15pi), -sin(0.15pi))`` and group 2 by ``r1 (sin(0.35pi), 0, 1 + cos(1.35pi))``,
    ``r1 = 0.15 mid_y``. ``"bust"``: tutorial 401 (biharmonic): group 0 fixed, group 1 by
    ``(0, -50, 0)``, every other group by ``(0, 0, -25)``.
    """
    if name == "knight":
        mid = 0.5 * (V.max(axis=0) + V.min(axis=0))
        t = 0.5
        r0, r1 = 0.25 * mid[0], 0.15 * mid[1]
        pi = math.pi
        return {
            0: np.array([r0 * math.sin(0.5 * t * 2 * pi), -(r0 + r0 * math.cos(pi + 0.5 * t * 2 * pi)), 0.0]),
            1: np.array([0.0, r1 + r1 * math.cos(pi + 0.15 * t * 2 * pi), -r1 * math.sin(0.15 * t * 2 * pi)]),
            2: np.array([r1 * math.sin(0.35 * t * 2 * pi), 0.0, r1 + r1 * math.cos(pi + 0.35 * t * 2 * pi)]),
        }
    if name == "bust":
        return {0: np.zeros(3), 1: np.array([0.0, -50.0, 0.0]), -1: np.array([0.0, 0.0, -25.0])}
    raise IglFaceError(f"no libigl set-up named {name!r}; known: {', '.join(LIBIGL_SETUPS)}")


def libigl_setup(name: str) -> tuple[Mesh, Handles]:
    """The mesh and moved handles of a libigl tutorial set-up (``"knight"``, ``"bust"``).

    Reads the shared data (``IGL_FACE_DATA``); raises ``IglFaceError`` when it is absent.
    """
    from igl_face import data
    from igl_face.mesh import load_mesh

    if name not in LIBIGL_SETUPS:
        raise IglFaceError(f"no libigl set-up named {name!r}; known: {', '.join(LIBIGL_SETUPS)}")
    mesh_rel, sel_rel = LIBIGL_SETUPS[name]
    mp, sp_ = data.find(mesh_rel), data.find(sel_rel)
    if mp is None or sp_ is None:
        raise IglFaceError(f"libigl set-up {name!r} needs {mesh_rel} and {sel_rel} under IGL_FACE_DATA")
    mesh = load_mesh(mp)
    handles = Handles.load(sp_, mesh.V, mesh.F)
    return mesh, handles.translated(libigl_group_moves(name, mesh.V))


def _jsonable_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """Scalars and small arrays (up to 256 numbers) of a method's diagnostics."""
    out = {}
    for k, v in info.items():
        if isinstance(v, np.ndarray) and v.size > 256:
            continue
        out[str(k)] = jsonable(v)
    return out


# ---- a model face ---------------------------------------------------------------------------
SMILE = {
    # ibug-68 landmark (1-based): its move in mm on a face the size of the SFM mean (scaled to others)
    31: (0.0, 0.0, 0.0),  # nose tip
    37: (0.0, 0.0, 0.0),  # right eye, outer corner
    46: (0.0, 0.0, 0.0),  # left eye, outer corner
    20: (0.0, 3.0, 0.0),  # right brow, raised
    25: (0.0, 3.0, 0.0),  # left brow, raised
    49: (-4.0, 6.0, 0.0),  # right mouth corner, up and out
    55: (4.0, 6.0, 0.0),  # left mouth corner, up and out
    52: (0.0, 0.0, 0.0),  # upper lip, centre
    58: (0.0, -2.0, 0.0),  # lower lip, centre, slightly down
    9: (0.0, 0.0, 0.0),  # chin
}
"""The model-face case: ten landmark handles, a smile with raised brows."""

SFM_DIAGONAL = 262.3
"""Bounding-box diagonal of the SFM mean face (mm), the scale ``SMILE`` is written for."""


def model_face_setup(model: Any = "sfm") -> tuple[Mesh, Handles]:
    """A model's mean face (a model instance) with the ten ``SMILE`` landmark handles moved.

    ``model`` is a ``MorphableModel`` or a name or ``.npz`` path for ``load_model``. The group of
    each handle is its ibug landmark number.
    """
    from igl_face.fitting.model_io import load_model

    m = load_model(model) if isinstance(model, (str, os.PathLike)) else model
    mesh = m.mesh()
    lms = np.array(sorted(SMILE))
    idx = m.landmark_vertices[lms - 1]
    if (idx < 0).any():
        raise IglFaceError(f"model '{m.name}' has no vertex for ibug landmark(s) {lms[idx < 0].tolist()}")
    scale = mesh.bbox_diagonal / SFM_DIAGONAL
    moves = np.array([SMILE[i] for i in lms]) * scale
    handles = Handles.from_vertices(idx, mesh.V[idx] + moves, groups=lms)
    return mesh, handles
