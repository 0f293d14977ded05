"""Batch fitting benchmark: ``igl-face fit-batch`` end to end against eos-py in a process pool.

    IGL_FACE_DATA=../shared/data python benchmarks/fit_batch.py [--faces 20000] [--eos-faces 1000]

Everything runs in this one invocation, so a busy machine slows every row alike: compare the
ratios. On a shared machine the wall-clock rate of 2 workers depends on how much of the second
core the neighbours leave; the fits per worker CPU-second (the workers' own CPU time, summed)
show the work per fit, which does not. Prints markdown tables:

1. Throughput, end to end as a user runs it: ``igl-face fit-batch MANIFEST --out DIR`` in a fresh
   process (interpreter start, model load, cluster start, reading the landmark files and image
   headers, writing Parquet: all included), on ``--faces`` synthetic faces (68 landmarks, 3 px
   noise, default pipeline model-contour / blendshapes / gauss-newton) and on the three shared
   photos repeated to the same count; with 1 and 2 local workers. Beside it: ``fit_batch`` alone in
   this process (arrays in memory), ``fit`` one face at a time, and eos-py's
   ``fit_shape_and_pose`` in a 2-process ``multiprocessing.Pool`` (one fit per call, each call
   reading its landmark file; pool start and model load included).
2. Memory: the peak resident memory of a worker for a quarter of the faces and for all of them
   (flat: chunks bound it, not the input's size).
3. Accuracy on synthetic faces: the mean per-vertex 3D error (mm) against the true shape and the
   rms landmark residual (px) of the batch (read back from its Parquet output), of ``fit`` on
   each face and of eos-py.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import igl_face
from igl_face.batch.output import read_results
from igl_face.fitting.landmarks import load_landmarks, save_landmarks
from igl_face.testing.fitting import synthetic_faces

PHOTOS = (("image_0010", ".png"), ("einstein", ".jpg"), ("takeo", ".ppm"))


def data_dir() -> Path:
    d = os.environ.get("IGL_FACE_DATA")
    if not d:
        sys.exit("set IGL_FACE_DATA to the shared data folder")
    return Path(d)


# ---- inputs ---------------------------------------------------------------------------------
def synthetic_manifest(folder: Path, model, n: int, seed: int = 0):
    L, S, a, e = synthetic_faces(model, n, noise_px=3.0, seed=seed)
    (folder / "lm").mkdir(parents=True)
    with open(folder / "faces.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "landmarks", "width", "height"])
        for i in range(n):
            save_landmarks(folder / "lm" / f"{i:06d}.pts", L[i])
            w.writerow([f"face{i:06d}", f"lm/{i:06d}.pts", int(S[i, 0]), int(S[i, 1])])
    return folder / "faces.csv", L, S, a, e


def photo_manifest(folder: Path, D: Path, n: int) -> Path:
    folder.mkdir(parents=True)
    with open(folder / "photos.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "landmarks", "image"])
        for i in range(n):
            name, ext = PHOTOS[i % 3]
            w.writerow([f"{name}-{i:06d}", os.fspath(D / "faces" / f"{name}.pts"),
                        os.fspath(D / "faces" / f"{name}{ext}")])
    return folder / "photos.csv"


# ---- runs -----------------------------------------------------------------------------------
def cli_run(manifest: Path, out: Path, workers: int, chunk: int) -> dict:
    """``igl-face fit-batch`` in a fresh process; wall time from its start to its exit."""
    cmd = [sys.executable, "-m", "igl_face", "fit-batch", os.fspath(manifest), "--out", os.fspath(out),
           "--workers", str(workers), "--chunk", str(chunk)]
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"fit-batch failed:\n{r.stderr}")
    info = json.loads((out / "_run.json").read_text())["last_invocation"]
    return {"wall": wall, "rows": info["rows"], "peak": info["peak_worker_memory_mb"],
            "status": info["status"], "cpu": info["worker_cpu_seconds"]}


_EOS = None


def _eos_init(D: str) -> None:
    global _EOS
    sys.path.insert(0, os.path.dirname(__file__))
    from fit import Eos

    _EOS = Eos(Path(D))


def _eos_one(job):
    path, size = job
    L = load_landmarks(path)
    V, _ = _EOS.fit(L, size)
    return V


def eos_pool(D: Path, jobs: list, processes: int = 2) -> tuple[float, list]:
    t = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(processes, initializer=_eos_init, initargs=(os.fspath(D),)) as pool:
        out = pool.map(_eos_one, jobs)
    return time.perf_counter() - t, out


# ---- accuracy -------------------------------------------------------------------------------
def vertex_error(model, V, a, e) -> float:
    return float(np.linalg.norm(V - model.shape(a, e), axis=1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=20000)
    ap.add_argument("--eos-faces", type=int, default=2000, help="faces for eos-py (0: skip)")
    ap.add_argument("--chunk", type=int, default=1000)
    ap.add_argument("--accuracy-faces", type=int, default=300)
    args = ap.parse_args()
    D = data_dir()
    model = igl_face.load_model("sfm")
    n = args.faces
    tmp = Path(tempfile.mkdtemp(prefix="igl-face-bench-"))
    print(f"# fit-batch benchmark: {n} faces, chunk {args.chunk}, {os.cpu_count()} cores "
          f"(load average at start {os.getloadavg()[0]:.1f}); all rows from this one run\n")
    syn, L, S, a, e = synthetic_manifest(tmp / "syn", model, n)
    pho = photo_manifest(tmp / "photos", D, n)
    quarter, *_ = synthetic_manifest(tmp / "syn4", model, max(n // 4, 1), seed=1)

    rows = []
    for label, man in (("synthetic", syn), ("3 photos repeated", pho)):
        for workers in (1, 2):
            r = cli_run(man, tmp / f"out-{label[:3]}-{workers}", workers, args.chunk)
            rows.append((label, f"igl-face fit-batch --workers {workers}", r["rows"], r["wall"], r["peak"],
                         r["cpu"]))
    mem_quarter = cli_run(quarter, tmp / "out-quarter", 2, args.chunk)

    igl_face.fit_batch(L[:64], S[:64], model=model)  # warm
    t, c = time.perf_counter(), time.process_time()
    inproc = igl_face.fit_batch(L, S, model=model)
    t_in, c_in = time.perf_counter() - t, time.process_time() - c
    m = min(n, 500)
    t, c = time.perf_counter(), time.process_time()
    singles = [igl_face.fit(L[i], tuple(int(v) for v in S[i]), model=model) for i in range(m)]
    t_single, c_single = (time.perf_counter() - t) * n / m, (time.process_time() - c) * n / m

    eos_rows = []
    if args.eos_faces:
        ne = min(args.eos_faces, n)
        jobs = [(os.fspath(tmp / "syn" / "lm" / f"{i:06d}.pts"), (int(S[i, 0]), int(S[i, 1])))
                for i in range(ne)]
        t_eos, eos_V = eos_pool(D, jobs)
        eos_label = "eos-py fit_shape_and_pose, Pool(2), one fit per call"
        eos_rows.append(("synthetic", eos_label, ne, t_eos))
        photo_jobs = [(os.fspath(D / "faces" / f"{PHOTOS[i % 3][0]}.pts"),
                       {0: (1280, 1024), 1: (817, 1024), 2: (150, 225)}[i % 3]) for i in range(ne)]
        t_eos_p, _ = eos_pool(D, photo_jobs)
        eos_rows.append(("3 photos repeated", eos_label, ne, t_eos_p))

    print("## Throughput (end to end from files, start-up included)\n")
    print("| faces | method | fits | seconds | fits/s | vs 1 worker | fits per worker CPU-second "
          "| peak worker MB |")
    print("|---|---|---|---|---|---|---|---|")
    one = {}
    for label, method, cnt, wall, peak, cpu in rows:
        fps = cnt / wall
        if method.endswith("1"):
            one[label] = fps
        print(f"| {label} | {method} | {cnt} | {wall:.1f} | {fps:.0f} | {fps / one[label]:.2f}x "
              f"| {cnt / cpu:.0f} | {peak:.0f} |")
    for label, method, cnt, wall in eos_rows:
        print(f"| {label} | {method} | {cnt} | {wall:.1f} | {cnt / wall:.0f} | | | |")
    print(f"| synthetic | fit_batch in-process (arrays in memory, 1 process) | {n} | {t_in:.1f} | "
          f"{n / t_in:.0f} | | {n / c_in:.0f} | |")
    print(f"| synthetic | fit, one face per call (1 process; {m} faces timed) | {n} | {t_single:.1f} | "
          f"{n / t_single:.0f} | | {n / c_single:.0f} | |")

    print("\n## Memory per worker (2 workers, synthetic)\n")
    print("| faces | peak worker MB |")
    print("|---|---|")
    print(f"| {mem_quarter['rows']} | {mem_quarter['peak']:.0f} |")
    print(f"| {rows[1][2]} | {rows[1][4]:.0f} |")

    k = min(args.accuracy_faces, n)
    t = read_results(tmp / "out-syn-2", columns=["id", "identity", "expression", "rms_residual_px", "status"])
    d = t.to_pydict()
    order = np.argsort(d["id"])[:k]
    ok = [i for i in order if d["status"][i] in ("ok", "not-converged")]
    idx = [int(d["id"][i][4:]) for i in ok]
    Vb = [model.shape(np.array(d["identity"][i], np.float64), np.array(d["expression"][i], np.float64))
          for i in ok]
    err_b = np.mean([vertex_error(model, V, a[j], e[j]) for V, j in zip(Vb, idx, strict=True)])
    rms_b = np.mean([d["rms_residual_px"][i] for i in ok])
    err_f = np.mean([vertex_error(model, singles[j].vertices, a[j], e[j]) for j in idx if j < m])
    rms_f = np.mean([singles[j].rms_residual_px for j in idx if j < m])
    err_in = np.mean([vertex_error(model, inproc.vertices(j), a[j], e[j]) for j in idx])
    print(f"\n## Accuracy (synthetic, first {k} faces; 3D error against the true shape)\n")
    print("| method | mean vertex error (mm) | rms landmark residual (px) |")
    print("|---|---|---|")
    print(f"| fit-batch (Parquet output, float32 coefficients) | {err_b:.3f} | {rms_b:.3f} |")
    print(f"| fit_batch in-process | {err_in:.3f} | {np.nanmean(inproc.rms_residual_px[idx]):.3f} |")
    print(f"| fit per face | {err_f:.3f} | {rms_f:.3f} |")
    if args.eos_faces:
        ke = [j for j in idx if j < len(eos_V)]
        err_e = np.mean([vertex_error(model, eos_V[j], a[j], e[j]) for j in ke])
        print(f"| eos-py | {err_e:.3f} | |")
    diff = max(float(np.abs(inproc.vertices(j) - singles[j].vertices).max()) for j in range(m)
               if inproc.ok[j])
    print(f"\nfit_batch vs fit, largest vertex difference over {m} faces: {diff:.2e} mm")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
