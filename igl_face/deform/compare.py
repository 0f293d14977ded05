"""Run deformers (and variants of one) on the same case, measure them, and decide between them.

``compare(mesh, handles, methods=[...])`` runs each method, a registered deformer by name or a
variant ``"arap@iterations=50,energy=elements"`` (``parse_method``: values read by the plugin's
schema), and records for each::

    prepare_seconds, solve_seconds          median of up to 5 timed runs (at most ~1 s each kind),
                                            after one warm-up prepare and solve on this very case
                                            that is not counted (JIT compilation, caches, first
                                            touches of memory excluded); prepare and solve apart
    handle_error, handle_error_relative     max_i |points_i(V) - target_i|, and / bbox diagonal
    arap_energy, dirichlet_energy           arap.arap_energy / dirichlet_energy of V0 -> V
    angle_distortion                        area-weighted mean over faces of the mean |change| of
                                            the three corner angles, degrees
    area_distortion                         area-weighted mean over faces of |log(area / rest area)|
    area_change, max_displacement           metrics.area_change (total, signed) / max_displacement

Every method and parameter is checked before any work (a bad one raises ``PluginError``). A
method whose capabilities exclude the case, or whose ``prepare`` refuses it (``DeformError``,
``HandleError``), is **skipped** with its reason. A method that crashes, returns no finite
result, or misses its handles by more than its declared tolerance (``Deformer.handle_tolerance``;
``1e-6`` of the diagonal unless the method declares ``approximate_handles`` and a tolerance of its
own, as Face IK does) is **failed**: it is kept in the report, marked, and never ranked.

The verdict (``ComparisonReport.verdict``) ranks the methods that met their handles by one
criterion (``rank_by``, default ``angle``: angle distortion, which no method here minimises by
construction; ARAP minimises the ARAP energy and the Laplacian methods a Dirichlet-type energy,
so ranking by those would crown each method on its own objective); each column states which
direction is better and marks its best value.

``write_report(report, out_dir)`` writes ``report.json`` (every number, parameter, status, the
verdict and the timing protocol), ``report.md`` (the same as tables) and ``report.png`` (every
result in a front and a side view with the mesh's up axis up, coloured by a per-face distortion,
``colour``), each atomically; with ``save_meshes`` also ``meshes/LABEL.obj`` per result.

``libigl_setup("knight")`` and ``libigl_setup("bust")`` give the libigl tutorial cases from the
shared data: the ARAP tutorial (405) with its knight and selection, each group moved as the
tutorial's animation moves it at ``anim_t = 0.5``, and the biharmonic tutorial (401) with the
bust of Max, group 1 moved by (0, -50, 0) and the other handle groups by (0, 0, -25).
``model_face_setup(model)`` gives a model's mean face with ten landmark handles and a smile
(``SMILE``), the case on which Face IK applies.
"""

from __future__ import annotations

import json
import math
import os
import re
import statistics
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.deform import arap, metrics
from igl_face.deform.deformer import HANDLE_TOLERANCE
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
    "angle_distortion",
    "area_distortion",
    "area_change",
    "max_displacement",
)
"""The numbers recorded for every method that ran, in report order."""

COLUMNS: dict[str, tuple[str, str]] = {
    # metric: (header, better): "lower", "|lower|" (closer to 0), or "" (no better direction)
    "prepare_seconds": ("prepare (s)", "lower"),
    "solve_seconds": ("solve (s)", "lower"),
    "handle_error": ("handle error", "lower"),
    "handle_error_relative": ("handle error / diag", "lower"),
    "arap_energy": ("ARAP energy", "lower"),
    "dirichlet_energy": ("Dirichlet energy", "lower"),
    "angle_distortion": ("angle distortion (deg)", "lower"),
    "area_distortion": ("area distortion", "lower"),
    "area_change": ("area change", "|lower|"),
    "max_displacement": ("max displacement", ""),
}
"""How each metric is shown and which direction is better."""

RANK_BY: dict[str, str] = {
    "angle": "angle_distortion",
    "area": "area_distortion",
    "arap-energy": "arap_energy",
    "dirichlet": "dirichlet_energy",
    "area-change": "area_change",
    "handle-error": "handle_error",
    "solve-time": "solve_seconds",
    "prepare-time": "prepare_seconds",
}
"""``--rank-by`` names and the metric each ranks by."""

DEFAULT_RANK_BY = "angle"

REPORT_FILES = ("report.json", "report.md", "report.png")

ROUNDING = 1e-12
"""A value this small relative to its scale (the diagonal for handle errors, the largest value of
its column otherwise) is rounding: shown as 0."""

TIMING = {
    "statistic": "median",
    "warm_up": "one prepare and solve on this case before timing, not counted (JIT compilation, caches)",
    "runs": "up to 5 timed runs of prepare and of solve, fewer once a kind has taken 1 s",
}


@dataclass(frozen=True)
class MethodSpec:
    """One method of a comparison: a deformer ``name`` with ``params``, shown as ``label``."""

    label: str
    name: str
    params: Mapping[str, Any] = field(default_factory=dict)


def parse_method(text: str) -> MethodSpec:
    """``"arap"`` or ``"arap@iterations=50,energy=elements"`` -> ``MethodSpec``.

    The parameter values are read by the plugin's schema (``Param.parse``), as ``--param``
    values are; an unknown method or parameter, or a bad value, raises ``PluginError``.
    """
    name, at, rest = text.strip().partition("@")
    name = name.strip()
    if not name:
        raise PluginError(f"method {text!r}: expected NAME or NAME@KEY=VALUE[,KEY=VALUE...]")
    cls = registry.get("deformer", name)
    texts: dict[str, str] = {}
    if at:
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise PluginError(f"method {text!r}: expected NAME@KEY=VALUE[,KEY=VALUE...], got {item!r}")
            if key.strip() in texts:
                raise PluginError(f"method {text!r}: parameter {key.strip()!r} given twice")
            texts[key.strip()] = value.strip()
    try:
        params = cls.parse_params(texts)
    except PluginError as exc:
        raise PluginError(f"method {text!r}: {exc}") from None
    label = name if not texts else name + "@" + ",".join(f"{k}={v}" for k, v in texts.items())
    return MethodSpec(label, name, params)


def parse_method_list(text: str) -> list[MethodSpec]:
    """``--methods arap,arap@iterations=50,laplacian@rotations=blend``: one parameter per variant."""
    out = []
    for item in text.split(","):
        if not item.strip():
            continue
        if "@" not in item and "=" in item:
            raise PluginError(f"--methods {text!r}: {item.strip()!r} is not a method; a variant with several "
                              "parameters goes in --method NAME@KEY=VALUE,KEY=VALUE (repeatable)")
        out.append(parse_method(item))
    return out


def _specs(methods: Sequence[str | MethodSpec] | None,
           params: Mapping[str, Mapping[str, Any]]) -> list[MethodSpec]:
    items = list(registry.names("deformer")) if methods is None else list(methods)
    specs = [m if isinstance(m, MethodSpec) else parse_method(m) for m in items]
    unknown = sorted(set(params) - {s.name for s in specs})
    if unknown:
        raise PluginError(f"compare: parameters given for methods not compared: {', '.join(unknown)}")
    specs = [MethodSpec(s.label, s.name, {**dict(params.get(s.name, {})), **dict(s.params)}) for s in specs]
    seen: set[str] = set()
    for s in specs:
        if s.label in seen:
            raise PluginError(f"compare: method {s.label!r} is listed twice; give each variant once")
        seen.add(s.label)
    return specs


@dataclass
class MethodResult:
    """One method's result on the case: the vertices, the metrics, its status and diagnostics.

    ``status`` is ``"ok"``, ``"approximate"`` (declares approximate handles and met its declared
    tolerance) or ``"failed"`` (``failure`` says why: it missed its handles).
    """

    name: str
    params: dict[str, Any]
    capabilities: list[str]
    V: np.ndarray
    metrics: dict[str, float | None]
    info: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    status: str = "ok"
    failure: str = ""
    tolerance: float = 0.0
    runs: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"method": self.name, "params": jsonable(self.params), "capabilities": self.capabilities,
                "status": self.status, "failure": self.failure or None,
                "handle_tolerance": self.tolerance, "timed_runs": dict(self.runs),
                **{k: self.metrics.get(k) for k in METRICS}, "info": _jsonable_info(self.info)}


@dataclass
class ComparisonReport:
    """Every method's result on one case, the methods skipped and failed with their reasons."""

    mesh: Mesh
    handles: Handles
    targets: np.ndarray
    results: dict[str, MethodResult]
    skipped: dict[str, str]
    case: str = ""
    failed: dict[str, str] = field(default_factory=dict)
    rank_by: str = DEFAULT_RANK_BY
    methods: dict[str, MethodSpec] = field(default_factory=dict)

    def verdict(self, rank_by: str | None = None) -> dict[str, Any]:
        """The ranking by ``rank_by`` (a ``RANK_BY`` name) of the methods that met their handles.

        Returns ``{"rank_by", "metric", "better", "ranking": [labels, best first], "values",
        "not_ranked": {label: why}, "best": {metric: [labels]}}``; ``best`` names, per column with
        a direction, the ranked methods with the best value (ties at rounding level shared).
        """
        key = rank_by or self.rank_by
        if key not in RANK_BY:
            raise IglFaceError(f"rank by {key!r}: expected one of {', '.join(RANK_BY)}")
        metric = RANK_BY[key]
        better = COLUMNS[metric][1]
        eligible = [n for n, r in self.results.items() if r.status != "failed"]
        not_ranked = {n: r.failure for n, r in self.results.items() if r.status == "failed"}
        not_ranked.update(self.failed)
        not_ranked = {n: why for n, why in not_ranked.items()}

        def score(n: str) -> float:
            v = self.results[n].metrics.get(metric)
            if v is None or not math.isfinite(v):
                return math.inf
            return abs(v) if better == "|lower|" else v

        ranking = sorted(eligible, key=lambda n: (score(n), n))
        return {"rank_by": key, "metric": metric, "better": _better_text(better), "ranking": ranking,
                "values": {n: self.results[n].metrics.get(metric) for n in ranking},
                "not_ranked": not_ranked, "best": self.best(eligible)}

    def best(self, eligible: Sequence[str]) -> dict[str, list[str]]:
        """Per metric with a better direction, the eligible methods whose shown value is best."""
        out: dict[str, list[str]] = {}
        for k, (_, better) in COLUMNS.items():
            if not better:
                continue
            vals = {n: self.shown_value(n, k) for n in eligible}
            vals = {n: (abs(v) if better == "|lower|" else v) for n, v in vals.items()
                    if v is not None and math.isfinite(v)}
            if vals:
                b = min(vals.values())
                tie = max(abs(b), 1e-300) * 1e-9
                out[k] = [n for n, v in vals.items() if v - b <= tie]
        return out

    def shown_value(self, label: str, metric: str) -> float | None:
        """The value as shown: rounding-level values (``ROUNDING`` of their scale) are 0."""
        v = self.results[label].metrics.get(metric)
        if v is None or not math.isfinite(v):
            return v
        if metric == "handle_error":
            scale = self.mesh.bbox_diagonal
        elif metric == "handle_error_relative":
            scale = 1.0
        else:
            col = [abs(r.metrics.get(metric) or 0.0) for r in self.results.values()]
            scale = max([c for c in col if math.isfinite(c)] + [0.0])
        return 0.0 if abs(v) <= ROUNDING * scale else v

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
            "better": {k: _better_text(b) for k, (_, b) in COLUMNS.items()},
            "verdict": self.verdict(),
            "timing": TIMING,
            "methods": {n: r.to_json() for n, r in self.results.items()},
            "skipped": dict(self.skipped),
            "failed": {**{n: r.failure for n, r in self.results.items() if r.status == "failed"},
                       **self.failed},
            "variants": {n: {"method": s.name, "params": jsonable(dict(s.params))} for n, s in self.methods.items()},
        }

    def to_markdown(self) -> str:
        return report_markdown(self)

    @property
    def all_failed(self) -> dict[str, str]:
        """Every failed method: crashed (``failed``) or missed its handles, with the reason."""
        return {**{n: r.failure for n, r in self.results.items() if r.status == "failed"}, **self.failed}

    def write(self, out_dir: str | os.PathLike[str], *, inputs: Sequence[str | os.PathLike[str]] = (),
              max_faces: int = 8000, view: str | None = None, colour: str = "angle",
              save_meshes: bool = False) -> dict[str, Path]:
        """``write_report(self, out_dir, ...)``."""
        return write_report(self, out_dir, inputs=inputs, max_faces=max_faces, view=view, colour=colour,
                            save_meshes=save_meshes)


def _better_text(better: str) -> str:
    return {"lower": "lower is better", "|lower|": "closer to 0 is better"}.get(better, "no better direction")


def compare(
    mesh: Mesh,
    handles: Handles,
    *,
    methods: Sequence[str | MethodSpec] | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    targets: np.ndarray | None = None,
    case: str = "",
    rank_by: str = DEFAULT_RANK_BY,
    timing: bool = True,
) -> ComparisonReport:
    """Run deformers on ``mesh`` with ``handles`` and measure each result.

    Parameters
    ----------
    mesh : the rest mesh (a model instance if Face IK should apply)
    handles : the handles; ``targets (k,3)`` overrides ``handles.targets``
    methods : deformer names or variants (``"arap@iterations=50"``, ``MethodSpec``); default:
        every registered deformer. An unknown name or parameter, or a label given twice, is a
        ``PluginError`` raised before any work.
    params : ``{method: {parameter: value}}`` for every variant of that method
    case : a label for the report
    rank_by : the verdict's criterion (``RANK_BY``)
    timing : time prepare and solve as ``TIMING`` says (``False``: one untimed run each, for
        regression checks, where the times are not wanted)

    Returns
    -------
    A ``ComparisonReport``; methods that do not apply are in ``report.skipped`` with the reason,
    methods that crashed in ``report.failed``; those that missed their handles are in
    ``report.results`` with ``status == "failed"``.
    """
    if not isinstance(mesh, Mesh):
        raise MeshError(f"compare: mesh must be an igl_face.Mesh, got {type(mesh).__name__}")
    if rank_by not in RANK_BY:
        raise IglFaceError(f"compare: rank_by {rank_by!r}: expected one of {', '.join(RANK_BY)}")
    handles.check(mesh.n_vertices)
    t = handles.targets if targets is None else handles.check_targets(targets)
    specs = _specs(methods, dict(params or {}))
    deformers: dict[str, Any] = {}
    for s in specs:  # every method and parameter checked before any work
        try:
            deformers[s.label] = registry.create("deformer", s.name, **dict(s.params))
        except PluginError as exc:
            raise PluginError(f"compare: {s.label}: {exc}") from None
    results: dict[str, MethodResult] = {}
    skipped: dict[str, str] = {}
    failed: dict[str, str] = {}
    for s in specs:
        cls = registry.get("deformer", s.name)
        reason = cannot_apply(cls.capabilities, mesh, handles)
        if reason:
            skipped[s.label] = reason
            continue
        deformer = deformers[s.label]
        try:
            warm = deformer.prepare(mesh, handles) if timing else None  # warm-up on this case, not counted
            prepared, t_prepare, n_prepare = _timed(lambda d=deformer: d.prepare(mesh, handles), timing)
        except (DeformError, HandleError) as exc:  # the method says it does not apply here
            skipped[s.label] = str(exc)
            continue
        except Exception as exc:  # a broken plugin must not take the comparison down
            failed[s.label] = f"{type(exc).__name__} in prepare: {exc}"
            continue
        try:
            if warm is not None:
                warm.solve(t)
            V, t_solve, n_solve = _timed(lambda p=prepared: np.asarray(p.solve(t), dtype=np.float64), timing)
            if V.shape != (mesh.n_vertices, 3) or not np.isfinite(V).all():
                raise DeformError(f"solve returned {V.shape} vertices, not finite ({mesh.n_vertices},3)")
        except Exception as exc:  # a crash, or no finite result: the method failed
            failed[s.label] = f"{type(exc).__name__} in solve: {exc}"
            continue
        m = {"prepare_seconds": t_prepare if timing else None, "solve_seconds": t_solve if timing else None,
             **measure(mesh, handles, t, V)}
        tol = _tolerance(deformer, mesh)
        status, failure = "ok", ""
        err = m["handle_error"] or 0.0
        if not err <= tol:
            status = "failed"
            failure = (f"misses its handles by {err:.3g} ({err / mesh.bbox_diagonal:.3g} of the diagonal; "
                       f"declared tolerance {tol:.3g})")
        elif "approximate_handles" in cls.capabilities:
            status = "approximate"
        results[s.label] = MethodResult(
            name=s.name, params=deformer.get_params(), capabilities=sorted(cls.capabilities), V=V,
            metrics=m, info=prepared.info, label=s.label, status=status, failure=failure, tolerance=tol,
            runs={"prepare": n_prepare, "solve": n_solve} if timing else {},
        )
    return ComparisonReport(mesh, handles, np.array(t), results, skipped, case, failed, rank_by,
                            {s.label: s for s in specs})


def _tolerance(deformer: Any, mesh: Mesh) -> float:
    """The method's declared handle tolerance (``Deformer.handle_tolerance``), or the default."""
    fn = getattr(deformer, "handle_tolerance", None)
    if callable(fn):
        tol = float(fn(mesh))
        if math.isfinite(tol) and tol >= 0:
            return tol
    return HANDLE_TOLERANCE * mesh.bbox_diagonal


def _timed(fn: Any, timing: bool, most: int = 5, budget: float = 1.0) -> tuple[Any, float, int]:
    """``(last value, median seconds, runs)`` of up to ``most`` calls of ``fn``, fewer past ``budget``."""
    times = []
    while True:
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        if not timing or len(times) >= most or sum(times) > budget:
            return out, statistics.median(times), len(times)


def measure(mesh: Mesh, handles: Handles, targets: np.ndarray, V: np.ndarray) -> dict[str, float | None]:
    """The result metrics of ``V (n,3)`` (all but the timings); ``None`` where one is undefined."""
    err = float(np.linalg.norm(handles.points(V) - targets, axis=1).max())
    diag = mesh.bbox_diagonal
    out: dict[str, float | None] = {
        "handle_error": err,
        "handle_error_relative": err / diag if diag > 0 else None,
    }
    V0, F = mesh.V, mesh.F
    for key, fn in (
        ("arap_energy", lambda: arap.arap_energy(V0, V, F)),
        ("dirichlet_energy", lambda: metrics.dirichlet_energy(V0, V, F)),
        ("angle_distortion", lambda: metrics.area_weighted_mean(metrics.face_angle_distortion(V0, V, F), V0, F)),
        ("area_distortion", lambda: metrics.area_weighted_mean(metrics.face_area_distortion(V0, V, F), V0, F)),
        ("area_change", lambda: metrics.area_change(V0, V, F)),
        ("max_displacement", lambda: metrics.max_displacement(V0, V)),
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


def params_text(params: Mapping[str, Any]) -> str:
    """``k=v k=v`` of a method's parameters, values as ``--param`` takes them."""
    def txt(v: Any) -> str:
        if v is None:
            return "none"
        if isinstance(v, bool):
            return "true" if v else "false"
        return f"{v:.6g}" if isinstance(v, float) else str(v)

    return " ".join(f"{k}={txt(v)}" for k, v in params.items()) or "(no parameters)"


def report_markdown(report: ComparisonReport) -> str:
    """The report as a Markdown document: the verdict, one table row per method, the parameters."""
    m = report.mesh
    h = report.handles
    v = report.verdict()
    header, _ = COLUMNS[v["metric"]]
    lines = [f"# Deformation comparison{': ' + report.case if report.case else ''}", "",
             f"Mesh: {m.n_vertices} vertices, {m.n_faces} faces, bounding-box diagonal "
             f"{m.bbox_diagonal:.4g}. Handles: {h.k} ({int((~h.is_vertex).sum())} surface points, "
             f"{'hard' if h.hard else 'soft'}).", "", "## Verdict", "",
             f"Ranked by **{header}** (`--rank-by {v['rank_by']}`; {v['better']}), among the methods that "
             "meet their handles" + (" (the default criterion: no method here minimises angle distortion "
                                     "by construction)" if v["rank_by"] == DEFAULT_RANK_BY else "") + ":", ""]
    if v["ranking"]:
        for i, n in enumerate(v["ranking"], 1):
            r = report.results[n]
            approx = " (approximate handles, within its declared tolerance)" if r.status == "approximate" else ""
            lines.append(f"{i}. `{n}`: {format_number(report.shown_value(n, v['metric']))}{approx}")
    else:
        lines.append("No method met its handles.")
    if v["not_ranked"]:
        lines += ["", "Not ranked (failed):", ""] + [f"- `{n}`: {why}" for n, why in v["not_ranked"].items()]
    cols = [k for k in METRICS if k != "handle_error"]
    head = ["method", "status"] + [_head(k) for k in cols]
    lines += ["", "## Measures", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best = v["best"]
    for name, r in report.results.items():
        cells = [f"`{name}`", "**FAILED**" if r.status == "failed" else r.status]
        for k in cols:
            text = format_number(report.shown_value(name, k))
            cells.append(f"**{text}**" if name in best.get(k, []) else text)
        lines.append("| " + " | ".join(cells) + " |")
    if not report.results:
        lines.append("| (no method ran) |" + " |" * (len(head) - 1))
    lines += ["", "Bold: the best value of the column among the ranked methods. Arrows: ↓ lower is better, "
              "→0 closer to 0 is better. Values at rounding level (below "
              f"{ROUNDING:g} of the diagonal for handle errors, of the column's largest value otherwise) "
              "are shown as 0.", "", "## Parameters", ""]
    for name, r in report.results.items():
        lines.append(f"- `{name}` ({r.name}): {params_text(r.params)}; handle tolerance {r.tolerance:.3g}")
    for name in [*report.failed, *report.skipped]:
        s = report.methods.get(name)
        if s is not None:
            lines.append(f"- `{name}` ({s.name}): {params_text(dict(s.params)) if s.params else 'defaults'}")
    if report.failed:
        lines += ["", "## Failed (crashed)", ""] + [f"- `{n}`: {why}" for n, why in report.failed.items()]
    if report.skipped:
        lines += ["", "## Skipped (does not apply)", ""] + [f"- `{n}`: {why}" for n, why in report.skipped.items()]
    lines += ["", "## How it was measured", "",
              f"Times: the {TIMING['statistic']} of up to 5 timed runs of prepare and, separately, of solve "
              "(fewer once one kind has taken 1 s); before them one warm-up prepare and solve on this case, "
              "not counted (JIT compilation and caches excluded). Energies are of the deformation from the "
              "rest mesh (ARAP: spokes and rims, best rotations; Dirichlet: of the displacement). Angle "
              "distortion: area-weighted mean over faces of the mean |change| of the three corner angles, in "
              "degrees; area distortion: area-weighted mean of |log(area / rest area)|; area change: the "
              "relative change of the total area. A method that misses its handles by more than its declared "
              f"tolerance ({HANDLE_TOLERANCE:g} of the diagonal unless it declares approximate handles and a "
              "tolerance of its own) is failed and not ranked.", ""]
    return "\n".join(lines)


def _head(metric: str) -> str:
    header, better = COLUMNS[metric]
    return header + {"lower": " ↓", "|lower|": " →0"}.get(better, "")


def format_number(x: float | None) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if x == 0:
        return "0"
    return f"{x:.4g}"


def mesh_file_name(label: str) -> str:
    """A file name for a method label (``arap@iterations=50`` -> ``arap@iterations=50.obj``)."""
    return re.sub(r"[^A-Za-z0-9@=.,_+-]", "_", label) + ".obj"


def write_report(
    report: ComparisonReport,
    out_dir: str | os.PathLike[str],
    *,
    inputs: Sequence[str | os.PathLike[str]] = (),
    max_faces: int = 8000,
    view: str | None = None,
    colour: str = "angle",
    save_meshes: bool = False,
) -> dict[str, Path]:
    """Write ``report.json``, ``report.md`` and ``report.png`` into ``out_dir`` (created if missing).

    Refuses an ``out_dir`` that is an existing file (an input, typically) and any output that
    would replace one of ``inputs``. The picture decimates meshes with more than ``max_faces``
    faces, colours every face by ``colour`` (``metrics.FACE_MEASURES``: displacement, arap,
    area, angle) and draws a front and a side view with the mesh's up axis up
    (``render.upright_cameras``), or the one view from world axis ``view`` (``"+z"``, ...).
    ``save_meshes`` also writes each result as ``meshes/LABEL.obj``. Returns ``{file name: path}``.
    """
    from igl_face.deform.render import axis_camera, draw_meshes, upright_cameras
    from igl_face.mesh import save_mesh

    if colour not in metrics.FACE_MEASURES:
        raise IglFaceError(f"colour {colour!r}: expected one of {', '.join(metrics.FACE_MEASURES)}")
    out = Path(out_dir).expanduser()
    if out.exists() and not out.is_dir():
        raise IglFaceError(f"output folder {os.fspath(out_dir)!r} is an existing file; refusing to use it")
    paths = {f: out / f for f in REPORT_FILES}
    if save_meshes:
        paths.update({f"meshes/{n}": out / "meshes" / mesh_file_name(n) for n in report.results})
    for p in paths.values():
        refuse_overwrite(p, *inputs)
    try:
        (out / "meshes" if save_meshes else out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise IglFaceError(f"cannot create output folder {os.fspath(out_dir)!r}: {exc}") from None

    cameras = [axis_camera(view)] if view else list(upright_cameras(report.mesh.V, report.mesh.F))
    fn, colour_label = metrics.FACE_MEASURES[colour]
    h = report.handles
    v = report.verdict()
    rank = {n: i for i, n in enumerate(v["ranking"], 1)}
    panels = []
    for name, r in report.results.items():
        head = (f"FAILED: {r.failure}" if r.status == "failed"
                else f"#{rank[name]} by {COLUMNS[v['metric']][0]}: {format_number(report.shown_value(name, v['metric']))}"
                + (" (approximate handles)" if r.status == "approximate" else ""))
        panels.append((name, r.V, f"{head}; handle error {format_number(report.shown_value(name, 'handle_error_relative'))} "
                       f"of diag; {params_text(r.params)}"))
    caption = [f"Ranked by {COLUMNS[v['metric']][0]} ({v['better']}): "
               + (", ".join(f"{i}. {n}" for i, n in enumerate(v["ranking"], 1)) or "no method met its handles")
               + f". Colour: {colour_label}, one scale for all."]
    caption += [f"Failed: {n}: {why}"[:160] for n, why in report.all_failed.items()]
    caption += [f"Skipped: {n}: {why}"[:160] for n, why in report.skipped.items()]
    caption.append("Times: median of up to 5 runs after one warm-up on this case (not counted).")
    draw_meshes(paths["report.png"], report.mesh.V, report.mesh.F, panels,
                rest_points=h.points(report.mesh.V), targets=report.targets, groups=h.groups,
                max_faces=max_faces, cameras=cameras, face_values=fn, colour_label=colour_label,
                caption=caption, failed=list(report.all_failed), title=report.case)
    doc = report.to_json()
    doc["picture"] = {"colour": colour, "colour_label": colour_label,
                      "views": [_cam_text(c) for c in cameras]}
    if save_meshes:
        for name, r in report.results.items():
            save_mesh(report.mesh.with_vertices(r.V), paths[f"meshes/{name}"])
        doc["meshes"] = {n: f"meshes/{mesh_file_name(n)}" for n in report.results}
    write_text(paths["report.json"], json.dumps(doc, indent=2, allow_nan=False) + "\n")
    write_text(paths["report.md"], report.to_markdown())
    return paths


def _cam_text(cam: Any) -> dict[str, list[float]]:
    return {"toward": [float(x) for x in cam.toward], "up": [float(x) for x in cam.up]}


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
