"""``igl-face fit-batch`` and ``igl-face batch-report``: fit whole data sets, summarise the result.

::

    igl-face fit-batch INPUT --out RESULTS [--chunk N] [--scheduler ADDRESS] [--workers N]
                       [--meshes DIR] [--group-by subject] [--ship-landmarks] [--detector NAME]
    igl-face batch-report RESULTS --out DIR [--worst N]

INPUT is a folder (every .pts/.ljson file under it, its photo beside it) or a CSV/Parquet
manifest (columns id, landmarks, image -- or width, height -- and optionally subject). A photo
without a landmark file (in a folder; in a manifest, a row with an image and no landmarks) has
its landmarks detected on the worker (--detector; the largest face), weighted by the detector's
confidences and fitted with the Huber loss as `igl-face fit` does; a photo without a face is a
row with status no-face. With --ship-landmarks the workers read no photo: a folder with photos
to detect is refused, and such manifest rows are read-errors.
RESULTS is a Parquet dataset, one row per input (schema in the README); rerunning the same command
after an interruption resumes it. Faces that cannot be read or fitted are rows with their
status and message; the command fails (exit 2) only for a bad input, option or model.
By default a local Dask cluster with one single-threaded worker per core runs the chunks;
--scheduler tcp://HOST:PORT runs them on an existing cluster instead (workers need igl-face and
the model, and the files at the same paths unless --ship-landmarks).
"""

from __future__ import annotations

import argparse

from igl_face.cli.options import count


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit-batch", help="fit every face of a folder or manifest (Dask, Parquet out)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="INPUT",
                   help="folder of landmark files and/or photos, or a .csv/.parquet manifest")
    p.add_argument("--out", required=True, metavar="RESULTS", help="results folder (Parquet dataset)")
    p.add_argument("--chunk", type=int, default=1000, metavar="N", help="faces per task (default 1000)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of an existing Dask scheduler (tcp://HOST:PORT)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--meshes", default=None, metavar="DIR", help="also write each face's mesh (binary PLY)")
    p.add_argument("--group-by", choices=["subject"], default=None,
                   help="fit each subject's photos jointly (one identity), one row per photo")
    p.add_argument("--ship-landmarks", action="store_true",
                   help="the driver reads the landmark files and image headers and sends the arrays "
                        "(for workers without shared storage)")
    p.add_argument("--detector", default="mediapipe",
                   help="landmark detector plugin for the photos without a landmark file (default: "
                        "mediapipe; recorded in the run: a resume must use the same)")
    p.add_argument("--model", default="sfm", help="model name or .npz path (default: sfm)")
    p.add_argument("--camera", default="scaled-orthographic", help="camera stage")
    p.add_argument("--contour", default="model-contour", help="contour stage")
    p.add_argument("--expression", default=None, help="expression stage (default: the model's kind)")
    p.add_argument("--identity", default="linear-prior", help="identity stage")
    p.add_argument("--refine", default="gauss-newton", help="refine stage, or 'none'")
    p.add_argument("--max-iterations", type=int, default=10)
    p.add_argument("--tolerance", type=float, default=1e-2)
    p.add_argument("--noise", type=float, default=None,
                   help="landmark noise as a fraction of the model's eye-corner distance")
    p.set_defaults(func=run_fit_batch)

    r = sub.add_parser("batch-report", help="summarise a fit-batch result (counts, histogram, worst faces)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("results", metavar="RESULTS", help="a fit-batch results folder")
    r.add_argument("--out", required=True, metavar="DIR", help="report folder (created if missing)")
    r.add_argument("--worst", type=count(0), default=20, metavar="N", help="worst fits to list and draw")
    r.set_defaults(func=run_report)


def run_fit_batch(args: argparse.Namespace) -> int:
    import os

    from igl_face.batch.engine import run_batch
    from igl_face.batch.job import JobConfig

    model = args.model
    if model.lower().endswith(".npz"):
        model = os.path.abspath(model)  # the workers may run elsewhere
    cfg = JobConfig(
        model=model, camera=args.camera, contour=args.contour, expression=args.expression,
        identity=args.identity, refine=None if args.refine == "none" else args.refine,
        max_iterations=args.max_iterations, tolerance=args.tolerance, noise=args.noise,
        group_by_subject=args.group_by == "subject",
        meshes=None if args.meshes is None else os.path.abspath(args.meshes), detector=args.detector,
    )
    s = run_batch(args.input, args.out, config=cfg, chunk=args.chunk, scheduler=args.scheduler,
                  workers=args.workers, ship_landmarks=args.ship_landmarks)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items()))
    resumed = f", {s['resumed_chunks']} chunks from a previous run" if s["resumed_chunks"] else ""
    print(f"fit-batch: {s['rows']} faces in {s['chunks']} chunks ({counts}){resumed}; "
          f"{s['seconds']:.1f} s, {s['faces_per_second']:.0f} faces/s on {s['workers']} workers "
          f"-> {args.out}")
    return 0


def run_report(args: argparse.Namespace) -> int:
    from igl_face.batch.report import batch_report

    s = batch_report(args.results, args.out, worst=args.worst)
    print(f"batch-report: {s['rows']} faces, " + ", ".join(f"{k} {v}" for k, v in s["status"].items())
          + f" -> {args.out}")
    return 0
