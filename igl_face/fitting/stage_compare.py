"""Compare fitter stage plugins on the same photos: every combination of the stages varied.

``compare_stages(photos, vary={"contour": ["model-contour", "convex-hull"], "refine":
["gauss-newton", "none"]})`` fits each photo with each combination (the other stages at their
defaults) and measures, per fit::

    landmark_error_px        rms distance of the inner landmarks (ibug 18-68, the ones with a fixed
                             model vertex) to the projections of their vertices, pixels
    landmark_error_iod       the same over the outer-eye-corner distance (ibug 37-46), a scale-free
                             normalised mean error as face alignment reports it
    outline_distance_px      mean distance of the 17 face-outline landmarks (ibug 1-17) to the
                             fitted mesh's projected silhouette (edges between a face turned to
                             the camera and one turned away, and open borders facing it): how well
                             the outline fits, whichever contour stage chose the correspondences
    iterations, converged    the fitter's
    seconds                  the median of 3 timed fits after one warm-up fit of the combination on
                             the photo, not counted (compilation, caches)

With several photos, the mean and the median of each measure per combination. ``"none"`` as a
refine value turns the refinement off.
"""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from igl_face.checks import check_count
from igl_face.errors import IglFaceError

MEASURES = ("landmark_error_px", "landmark_error_iod", "outline_distance_px", "iterations", "seconds")
STAGE_KINDS = ("camera", "contour", "expression", "identity", "refine")


@dataclass(frozen=True)
class Photo:
    """One photo: a name, the image ``(h,w[,c])`` array and its ``(68,2)`` landmarks, with the
    ``weights``/``loss`` options of their fits (``PhotoLandmarks.fit_options``) and whether they
    were ``detected`` (drawn so in the overlays)."""

    name: str
    image: np.ndarray
    landmarks: np.ndarray
    fit_options: Mapping[str, Any] = field(default_factory=dict)
    detected: bool = False


def combinations(vary: Mapping[str, Sequence[str]]) -> list[dict[str, str]]:
    """Every combination of the varied stages, in the order given: ``[{kind: name}, ...]``."""
    from igl_face.registry import registry

    for kind, names in vary.items():
        if kind not in STAGE_KINDS:
            raise IglFaceError(f"--vary {kind}=...: {kind!r} is not a stage kind ({', '.join(STAGE_KINDS)})")
        if not names:
            raise IglFaceError(f"--vary {kind}=: give at least one {kind} plugin")
        if len(set(names)) != len(names):
            raise IglFaceError(f"--vary {kind}={','.join(names)}: a plugin is listed twice")
        for n in names:
            if not (kind == "refine" and n == "none"):
                registry.get(kind, n)  # PluginError naming the unknown plugin
    keys = list(vary)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(vary[k] for k in keys))]


def combination_label(combo: Mapping[str, str]) -> str:
    """``contour=model-contour refine=none``."""
    return " ".join(f"{k}={v}" for k, v in combo.items())


def silhouette_segments(result: Any) -> np.ndarray:
    """``(e,2,2)`` pixel segments of the fitted mesh's projected silhouette."""
    V = result.vertices
    F = np.asarray(result.model.faces, np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    front = n @ result.camera.depth_axis > 0
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    side = np.tile(front, 3)
    uniq, inv, counts = np.unique(E, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    n_front = np.bincount(inv, weights=side.astype(float), minlength=len(uniq))
    sil = ((counts == 2) & (n_front == 1)) | ((counts == 1) & (n_front == 1))
    xy = result.camera.project(V)
    return xy[uniq[sil]]


def point_segment_distance(P: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(k,)`` distance of each point ``P (k,2)`` to the nearest segment of ``S (e,2,2)``."""
    a, b = S[:, 0][None], S[:, 1][None]
    d = b - a
    t = np.clip(((P[:, None] - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0, 1)
    q = a + t[..., None] * d
    return np.linalg.norm(P[:, None] - q, axis=-1).min(axis=1)


def measure_fit(result: Any) -> dict[str, float]:
    """The measures of one ``FitResult`` (all but the time)."""
    from igl_face.fitting.outline import fixed_correspondences

    L = result.landmarks
    corr = fixed_correspondences(result.model)
    inner = np.arange(17, 68)
    use = inner[(corr[inner] >= 0) & np.isfinite(L[inner]).all(axis=1)]
    proj = result.camera.project(result.vertices[corr[use]])
    err = np.linalg.norm(proj - L[use], axis=1)
    iod = float(np.linalg.norm(L[36] - L[45])) if np.isfinite(L[[36, 45]]).all() else float("nan")
    outline = L[:17][np.isfinite(L[:17]).all(axis=1)]
    S = silhouette_segments(result)
    od = float(point_segment_distance(outline, S).mean()) if len(outline) and len(S) else float("nan")
    rms = float(np.sqrt(np.mean(err**2))) if err.size else float("nan")
    return {
        "landmark_error_px": rms,
        "landmark_error_iod": rms / iod if iod > 0 else float("nan"),
        "outline_distance_px": od,
        "iterations": float(result.iterations),
        "converged": bool(result.converged),
    }


MAX_REPEATS = 1000
"""The most timed fits per combination and photo (``repeats``): more is a hang, not a measurement."""


def compare_stages(
    photos: Sequence[Photo], vary: Mapping[str, Sequence[str]], *, model: Any = None, repeats: int = 3
) -> dict[str, Any]:
    """Fit every photo with every combination of ``vary``; see the module docstring.

    Returns ``{"combinations": [labels], "fits": {label: [per-photo dict, with the FitResult
    under "result"]}, "summary": {label: {measure: {"mean", "median"}}}}``.
    """
    from igl_face.fitting.api import fit
    from igl_face.fitting.model_io import load_model
    from igl_face.image import image_size

    if not photos:
        raise IglFaceError("fit-compare: no photo")
    repeats = check_count(repeats, "fit-compare: repeats", lo=1, hi=MAX_REPEATS)
    m = load_model(model or "sfm") if model is None or isinstance(model, str) else model
    combos = combinations(vary)
    fits: dict[str, list[dict[str, Any]]] = {}
    for combo in combos:
        label = combination_label(combo)
        stages = {k: (None if (k == "refine" and v == "none") else v) for k, v in combo.items()}
        rows = []
        for ph in photos:
            size = image_size(ph.image)
            fit(ph.landmarks, size, model=m, **ph.fit_options, **stages)  # warm-up, not counted
            times, r = [], None
            for _ in range(max(1, repeats)):
                t0 = time.perf_counter()
                r = fit(ph.landmarks, size, model=m, **ph.fit_options, **stages)
                times.append(time.perf_counter() - t0)
            rows.append(
                {"photo": ph.name, **measure_fit(r), "seconds": statistics.median(times), "result": r}
            )
        fits[label] = rows
    summary = {
        label: {
            k: {
                "mean": _stat(statistics.fmean, [row[k] for row in rows]),
                "median": _stat(statistics.median, [row[k] for row in rows]),
            }
            for k in MEASURES
        }
        for label, rows in fits.items()
    }
    return {
        "combinations": [combination_label(c) for c in combos],
        "vary": {k: list(v) for k, v in vary.items()},
        "fits": fits,
        "summary": summary,
        "timing": f"median of {max(1, repeats)} fits after one warm-up fit, not counted",
    }


def _stat(fn: Any, xs: list[float]) -> float | None:
    ys = [x for x in xs if x is not None and np.isfinite(x)]
    return float(fn(ys)) if ys else None


HEADERS = {
    "landmark_error_px": "landmark error (px) ↓",
    "landmark_error_iod": "landmark error / eye-corner distance ↓",
    "outline_distance_px": "outline distance (px) ↓",
    "iterations": "iterations ↓",
    "seconds": "time (s) ↓",
}


def stage_report_markdown(res: Mapping[str, Any]) -> str:
    """The comparison as Markdown: per combination mean and median over the photos, then per photo."""
    photos = [row["photo"] for row in next(iter(res["fits"].values()))]
    lines = [
        "# Fitter stage comparison",
        "",
        f"{len(res['combinations'])} combinations of "
        + ", ".join(f"{k} ({', '.join(v)})" for k, v in res["vary"].items())
        + f" on {len(photos)} photo(s): {', '.join(photos)}. Other stages at their defaults. "
        f"Time: {res['timing']}.",
        "",
    ]
    stats = ("mean", "median") if len(photos) > 1 else ("mean",)
    head = ["combination"] + [
        f"{HEADERS[k]}{' ' + s if len(stats) > 1 else ''}" for k in MEASURES for s in stats
    ]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best = {
        (k, s): min(
            (res["summary"][c][k][s] for c in res["combinations"] if res["summary"][c][k][s] is not None),
            default=None,
        )
        for k in MEASURES
        for s in stats
    }
    for c in res["combinations"]:
        cells = [f"`{c}`"]
        for k in MEASURES:
            for s in stats:
                v = res["summary"][c][k][s]
                t = "n/a" if v is None else f"{v:.4g}"
                cells.append(f"**{t}**" if v is not None and v == best[(k, s)] else t)
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Bold: the best of the column. Landmark error: rms over the inner landmarks (ibug 18-68) of "
        "the distance to their model vertices' projections; outline distance: mean distance of the 17 "
        "outline landmarks to the fitted mesh's projected silhouette.",
        "",
        "## Per photo",
        "",
        "| photo | combination | landmark error (px) | outline distance (px) | iterations | converged | "
        "time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, rows in res["fits"].items():
        for row in rows:
            lines.append(
                f"| {row['photo']} | `{c}` | {row['landmark_error_px']:.4g} | "
                f"{row['outline_distance_px']:.4g} | {int(row['iterations'])} | {row['converged']} | "
                f"{row['seconds']:.4g} |"
            )
    return "\n".join(lines) + "\n"


def draw_overlay_grid(path: Any, photos: Sequence[Photo], res: Mapping[str, Any], cell: int = 300) -> None:
    """One row per photo, one column per combination: the fit overlaid on the face crop."""
    import cv2
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from igl_face.files import atomic_path
    from igl_face.image.overlay import draw_fit

    combos = res["combinations"]
    rows, cols = len(photos), len(combos)
    w_in, h_in = 3.2, 3.6
    fig = Figure(figsize=(cols * w_in, rows * h_in + 0.3), dpi=90)
    FigureCanvasAgg(fig)
    H = rows * h_in + 0.3
    for i, ph in enumerate(photos):
        for j, c in enumerate(combos):
            row = res["fits"][c][i]
            img = draw_fit(ph.image, row["result"], detected=ph.detected)
            s = cell / max(img.shape[:2])
            img = cv2.resize(
                img,
                (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))),
                interpolation=cv2.INTER_AREA,
            )
            ax = fig.add_axes((j / cols + 0.01 / cols, 1 - ((i + 1) * h_in) / H, 0.98 / cols, 0.8 * h_in / H))
            ax.imshow(img)
            ax.set_axis_off()
            ax.set_title(
                f"{ph.name}\n{c}\nlandmarks {row['landmark_error_px']:.2f} px, outline "
                f"{row['outline_distance_px']:.2f} px, {int(row['iterations'])} it",
                fontsize=7,
            )
    fig.text(
        0.005,
        0.005,
        "blue discs: given landmarks; orange crosses: fitted points; wireframe: fitted mesh",
        fontsize=7,
    )
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")


def write_stage_report(out: Any, photos: Sequence[Photo], res: Mapping[str, Any]) -> dict[str, Any]:
    """Write ``fit-compare.md``, ``fit-compare.json`` and ``overlays.png`` into folder ``out``."""
    import json
    from pathlib import Path

    from igl_face.files import write_text
    from igl_face.jsonable import jsonable

    out = Path(out)
    doc = {
        "combinations": res["combinations"],
        "vary": res["vary"],
        "timing": res["timing"],
        "measures": list(MEASURES),
        "summary": res["summary"],
        "fits": {
            c: [
                {k: v for k, v in row.items() if k != "result"}
                | {
                    "stages": {
                        k: (None if s is None else {"name": s.name, "params": jsonable(s.get_params())})
                        for k, s in row["result"].stages.items()
                    }
                }
                for row in rows
            ]
            for c, rows in res["fits"].items()
        },
    }
    write_text(out / "fit-compare.json", json.dumps(jsonable(doc), indent=1) + "\n")
    write_text(out / "fit-compare.md", stage_report_markdown(res))
    draw_overlay_grid(out / "overlays.png", photos, res)
    return {n: out / n for n in ("fit-compare.md", "fit-compare.json", "overlays.png")}
