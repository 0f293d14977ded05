"""The comparison's report files: ``report.md`` (verdict, measures, parameters, protocol),
``report.json`` and ``report.png`` (``igl_face.deform.render``), and the result meshes.

``write_report(report, out_dir)`` writes them from a ``compare.ComparisonReport``.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from igl_face.deform import metrics
from igl_face.deform.compare import (
    COLUMNS,
    DEFAULT_RANK_BY,
    METRICS,
    REPORT_FILES,
    ROUNDING,
    TIMING,
    ComparisonReport,
)
from igl_face.deform.deformer import HANDLE_TOLERANCE
from igl_face.errors import IglFaceError
from igl_face.files import refuse_overwrite, write_text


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
            approx = (" (approximate handles, within its declared tolerance)"
                      if r.status == "approximate" else "")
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
        lines += ["", "## Skipped (does not apply)", ""]
        lines += [f"- `{n}`: {why}" for n, why in report.skipped.items()]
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
                else f"#{rank[name]} by {COLUMNS[v['metric']][0]}: "
                     f"{format_number(report.shown_value(name, v['metric']))}"
                + (" (approximate handles)" if r.status == "approximate" else ""))
        err = format_number(report.shown_value(name, "handle_error_relative"))
        panels.append((name, r.V, f"{head}; handle error {err} "
                       f"of diag; {params_text(r.params)}"))
    caption = [f"Ranked by {COLUMNS[v['metric']][0]} ({v['better']}): "
               + (", ".join(f"{i}. {n}" for i, n in enumerate(v["ranking"], 1))
                  or "no method met its handles")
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


