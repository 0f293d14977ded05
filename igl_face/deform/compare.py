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

import math
import os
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
    if isinstance(methods, (str, MethodSpec)):
        methods = [methods]  # one method, not the letters of its name
    items = list(registry.names("deformer")) if methods is None else list(methods)
    if not items:
        raise PluginError("compare: methods is empty; give at least one deformer (or None for all)")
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
            "variants": {n: {"method": s.name, "params": jsonable(dict(s.params))}
                         for n, s in self.methods.items()},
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
        ("angle_distortion",
         lambda: metrics.area_weighted_mean(metrics.face_angle_distortion(V0, V, F), V0, F)),
        ("area_distortion",
         lambda: metrics.area_weighted_mean(metrics.face_area_distortion(V0, V, F), V0, F)),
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


def _jsonable_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """Scalars and small arrays (up to 256 numbers) of a method's diagnostics."""
    out = {}
    for k, v in info.items():
        if isinstance(v, np.ndarray) and v.size > 256:
            continue
        out[str(k)] = jsonable(v)
    return out




from igl_face.deform.cases import (  # noqa: E402  (the set-ups, importable from here as before)
    LIBIGL_SETUPS,
    SFM_DIAGONAL,
    SMILE,
    libigl_group_moves,
    libigl_setup,
    model_face_setup,
)
from igl_face.deform.report import (  # noqa: E402  (the report files, importable from here as before)
    format_number,
    mesh_file_name,
    params_text,
    report_markdown,
    write_report,
)

__all__ = [
    "COLUMNS", "DEFAULT_RANK_BY", "LIBIGL_SETUPS", "METRICS", "RANK_BY", "REPORT_FILES", "SFM_DIAGONAL",
    "SMILE",
    "TIMING", "ComparisonReport", "MethodResult", "MethodSpec", "cannot_apply", "compare", "format_number",
    "libigl_group_moves", "libigl_setup", "measure", "mesh_file_name", "model_face_setup", "params_text",
    "parse_method", "parse_method_list", "report_markdown", "write_report",
]
