"""The summary of a comparison suite: ``summary.md``, ``summary.json`` and ``summary.png``.

One row per case: the winner and ranking by the suite's criterion, the failed and skipped
methods, and with ``--check`` each method's distance from its reference; the picture is a grid,
one row per case (rest mesh, then the ranked methods best first, front view, each case on its
own colour scale of the chosen per-face distortion).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.files import atomic_path, write_text


def _num(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return "0" if x == 0 else f"{x:.4g}"


def write_summary(
    rows: list[dict[str, Any]], out: Path, *, mode: str, colour: str, suite: Any
) -> dict[str, Any]:
    """Write the three summary files into ``out``; returns the summary (``status`` 0 or 1)."""
    moved = [(r["case"], d) for r in rows for d in r.get("deviations", []) if d["failed"]]
    errors = {r["case"]: r["error"] for r in rows if r.get("error")}
    failed = {f"{r['case']}/{m}": why for r in rows for m, why in (r.get("failed") or {}).items()}
    status = 1 if (moved or errors or failed) else 0
    lines = [
        f"# Comparison suite: {suite.path.name}",
        "",
        f"{len(rows)} cases, ranked by `{suite.rank_by}` among the methods that meet their handles"
        + (" (checked against their references)" if mode == "check" else "")
        + ".",
        "",
        "| case | vertices | ranking (best first) | best value | failed | skipped |"
        + (" regression |" if mode == "check" else ""),
        "|---|---|---|---|---|---|" + ("---|" if mode == "check" else ""),
    ]
    for r in rows:
        if r.get("error"):
            lines.append(
                f"| {r['case']} | | **ERROR**: {r['error']} | | | |" + (" |" if mode == "check" else "")
            )
            continue
        v = r["verdict"]
        best = v["ranking"][0] if v["ranking"] else None
        cells = [
            r["case"],
            str(r["n_vertices"]),
            ", ".join(f"`{n}`" for n in v["ranking"]) or "none",
            f"{_num(v['values'].get(best))} ({best})" if best else "",
            ", ".join(f"`{n}`" for n in r["failed"]) or "",
            ", ".join(f"`{n}`" for n in r["skipped"]) or "",
        ]
        if mode == "check":
            bad = [d for d in r["deviations"] if d["failed"]]
            worst = max((d["distance"] or 0.0 for d in r["deviations"]), default=0.0)
            cells.append("; ".join(d["message"] for d in bad) if bad else f"ok (largest {worst:.3g} of diag)")
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Each case's full report: `CASE/report.md`. Picture: `summary.png` (colour: {colour}).",
        "",
    ]
    if mode == "check":
        lines.append(
            f"Regression: {'FAILED' if moved else 'passed'}; {len(moved)} method(s) moved or changed."
        )
    doc = {
        "suite": str(suite.path),
        "mode": mode,
        "rank_by": suite.rank_by,
        "colour": colour,
        "status": status,
        "cases": [{k: v for k, v in r.items() if k != "picture"} for r in rows],
        "moved": [{"case": c, **d} for c, d in moved],
        "errors": errors,
        "failed": failed,
    }
    write_text(out / "summary.json", json.dumps(doc, indent=1, default=_default) + "\n")
    write_text(out / "summary.md", "\n".join(lines) + "\n")
    draw_grid(out / "summary.png", rows, colour)
    return doc


def _default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return None


def draw_grid(path: Path, rows: list[dict[str, Any]], colour: str) -> None:
    """One row per case, one panel per ranked method (rest mesh first), front view."""
    import matplotlib
    from matplotlib import colors
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from igl_face.deform.metrics import FACE_MEASURES
    from igl_face.deform.render import View, _draw_surface

    good = [r for r in rows if r.get("picture")]
    cols = max([len(r["picture"]["panels"]) for r in good] + [1])
    pw, ph = 2.0, 2.2
    fig = Figure(figsize=(cols * pw + 0.3, max(len(rows), 1) * ph + 0.4), dpi=90)
    FigureCanvasAgg(fig)
    W, H = cols * pw + 0.3, max(len(rows), 1) * ph + 0.4
    cmap = matplotlib.colormaps["viridis"]
    for i, r in enumerate(rows):
        y0 = 1 - (0.2 + (i + 1) * ph) / H
        fig.text(0.005, y0 + ph / H - 0.01, r["case"], fontsize=8, fontweight="bold", va="top")
        if not r.get("picture"):
            fig.text(0.05, y0 + 0.5 * ph / H, f"error: {r.get('error')}"[:120], fontsize=7, color="#c00000")
            continue
        pic = r["picture"]
        cam = View(np.asarray(pic["toward"], float), np.asarray(pic["up"], float))
        vals = np.concatenate([p["values"] for p in pic["panels"][1:]] or [np.zeros(1)])
        vmax = float(np.percentile(vals, 99)) if vals.size else 1.0
        norm = colors.Normalize(0.0, vmax if vmax > 0 else 1.0)
        pts = np.vstack([cam.project(p["V"].astype(float))[0] for p in pic["panels"]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        half, mid = 0.55 * max(float((hi - lo).max()), 1e-12), 0.5 * (lo + hi)
        light = cam.toward + 0.35 * cam.up + 0.25 * cam.right
        light /= np.linalg.norm(light)
        for j, p in enumerate(pic["panels"]):
            ax = fig.add_axes(((0.3 + j * pw) / W, y0, 0.95 * pw / W, 0.82 * ph / H))
            ax.set_axis_off()
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_aspect("equal")
            rank = "" if j == 0 else f"#{j} "
            ax.set_title(rank + p["name"], fontsize=6)
            rgb = None if j == 0 else cmap(norm(p["values"].astype(float)))[:, :3]
            _draw_surface(ax, p["V"].astype(float), p["F"].astype(np.int64), cam, light, rgb)
    fig.text(
        0.005,
        0.005,
        f"colour: {FACE_MEASURES[colour][1]}, each case on its own scale (99th percentile)",
        fontsize=6,
    )
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
