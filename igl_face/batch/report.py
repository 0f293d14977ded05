"""A batch's summary: counts by status, the residual distribution, the worst faces and overlays.

``batch_report(results, out)`` writes into ``out``: ``summary.json`` and ``summary.md`` (rows,
counts by status, residual percentiles), ``residuals.png`` (histogram of the rms landmark
residual of the fitted faces), ``worst.csv`` (the worst fits and every face that was not fitted,
with their files and messages) and ``overlays/`` (the worst fits drawn on their photos, where the
photos exist, drawn as ``igl-face fit`` draws them: detected landmarks marked as detected).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.batch.output import read_results
from igl_face.errors import IglFaceError
from igl_face.files import write_bytes, write_text

_COLUMNS = ["id", "status", "message", "rms_residual_px", "landmarks_file", "image_file", "model"]


def batch_report(results: str | os.PathLike[str], out: str | os.PathLike[str], *, worst: int = 20) -> dict:
    """Write the report of the results folder ``results`` into the folder ``out``; returns the
    summary (also in ``summary.json``)."""
    t = read_results(results, columns=_COLUMNS)
    outp = Path(out)
    if outp.exists() and not outp.is_dir():
        raise IglFaceError(f"--out {os.fspath(out)!r} exists and is not a folder")
    if outp.resolve() == Path(results).resolve():
        raise IglFaceError("--out must not be the results folder itself")
    outp.mkdir(parents=True, exist_ok=True)
    d = t.to_pydict()
    status = np.array(d["status"], object)
    rms = np.array([np.nan if v is None else v for v in d["rms_residual_px"]], np.float64)
    names, counts = np.unique(status.astype(str), return_counts=True)
    fitted = np.isfinite(rms)
    pct = {}
    if fitted.any():
        for q in (50, 90, 95, 99, 100):
            pct[f"p{q}"] = float(np.percentile(rms[fitted], q))
        pct["mean"] = float(rms[fitted].mean())
    summary = {"rows": len(status), "status": {str(k): int(v) for k, v in zip(names, counts, strict=True)},
               "rms_residual_px": pct}
    order = np.argsort(np.where(fitted, -rms, np.inf), kind="stable")[: max(worst, 0)]
    bad = np.flatnonzero(~fitted)
    listed = list(order) + [i for i in bad if i not in set(order)]
    _worst_csv(outp / "worst.csv", d, listed)
    _histogram(outp / "residuals.png", rms[fitted])
    n_over = _overlays(results, outp / "overlays", d, order[fitted[order]])
    summary["overlays"] = n_over
    write_text(outp / "summary.json", json.dumps(summary, indent=1))
    lines = [f"# Batch report: {os.fspath(results)}", "", f"{summary['rows']} faces", "",
             "| status | faces |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in summary["status"].items()]
    if pct:
        lines += ["", "rms landmark residual of the fitted faces (px): "
                  + ", ".join(f"{k} {v:.2f}" for k, v in pct.items())]
    lines += ["", f"Worst fits and faces not fitted: worst.csv; {n_over} overlays in overlays/.", ""]
    write_text(outp / "summary.md", "\n".join(lines))
    return summary


def _worst_csv(path: Path, d: dict, idx: list[int]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(_COLUMNS[:6])
    for i in idx:
        w.writerow([d[c][i] if d[c][i] is not None else "" for c in _COLUMNS[:6]])
    write_text(path, buf.getvalue())


def _histogram(path: Path, rms: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    if rms.size:
        ax.hist(rms, bins=min(60, max(10, int(np.sqrt(rms.size)))), color="#4a7fb5")
    ax.set_xlabel("rms landmark residual (px)")
    ax.set_ylabel("faces")
    ax.set_title(f"{rms.size} fitted faces")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def _overlays(results: str | os.PathLike[str], folder: Path, d: dict, idx: np.ndarray) -> int:
    """Draw the fits ``idx`` on their photos; returns how many were drawn."""
    have = [i for i in idx if d["image_file"][i] and Path(d["image_file"][i]).is_file()]
    if not have:
        return 0
    from igl_face.batch.schema import camera_from_struct
    from igl_face.fitting.result import FitResult
    from igl_face.image import read_image, write_image
    from igl_face.image.overlay import draw_fit

    full = read_results(results)
    cam_col = next(c for c in full.column_names if c.startswith("camera_"))
    folder.mkdir(exist_ok=True)
    models: dict[str, Any] = {}
    n = 0
    for rank, i in enumerate(have):
        cols = ("model_source", "identity", "expression", "landmarks", "projected", cam_col, "iterations",
                "converged", "width", "height", "landmarks_detected")
        row = {c: full[c][int(i)].as_py() if c in full.column_names else None for c in cols}
        try:
            img = read_image(d["image_file"][i])
            name = row["model_source"]
            if name not in models:
                from igl_face.fitting.model_io import load_model

                models[name] = load_model(name)
            lm = np.array(row["landmarks"], np.float64).reshape(68, 2)
            proj = np.array(row["projected"], np.float64).reshape(68, 2)
            result = FitResult(
                model=models[name], identity=np.array(row["identity"], np.float64),
                expression=np.array(row["expression"], np.float64), camera=camera_from_struct(row[cam_col]),
                landmarks=lm, correspondences=np.full(68, -1), projected=proj,
                residuals=np.linalg.norm(proj - lm, axis=1), iterations=row["iterations"],
                converged=row["converged"], history=(), image_size=(row["width"], row["height"]))
            safe = re.sub(r"[^A-Za-z0-9._-]+", "_", str(d["id"][i]))[:80]
            write_image(folder / f"{rank:03d}_{safe}.png",
                        draw_fit(img, result, detected=bool(row["landmarks_detected"])))
            n += 1
        except IglFaceError:
            continue  # an unreadable photo or model: the face stays listed in worst.csv
    return n
