"""Fit time on a Basel-Face-Model-sized model: igl-face's ``bfm2017`` loader and the fitter.

    IGL_FACE_DATA=../shared/data python benchmarks/bfm.py [--repeats 10]

The real model is not redistributable, so the benchmark writes a synthetic file in the BFM 2017
HDF5 layout with the real model's sizes (53 490 vertices, 199 shape and 100 expression
components, float32 as distributed) into a temporary folder, with eos's real ibug mapping and
contours (``IGL_FACE_DATA/bfm``): the mapped vertices get the positions of the Surrey Face Model's
landmarks, the others a smooth surface; the bases are random smooth fields. Printed: load time,
the median fit time (default stages, 68 landmarks projected from a random face, 1 px noise)
against the Surrey Face Model's in the same run, how many basis rows the fit touched, and the
time to build the full mesh once at the end.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

import igl_face
from igl_face.fitting.camera import Camera, rotation_from_euler
from igl_face.fitting.state import fit_cache

N, P, Q = 53490, 199, 100


def write_synthetic_bfm2017(path: Path, sfm, mapping: Path, rng) -> None:
    from igl_face.fitting.mapping import read_landmark_mapping

    lm = read_landmark_mapping(mapping, N)
    side = int(np.ceil(np.sqrt(N)))
    c = np.linspace(-1, 1, side)
    X, Y = np.meshgrid(c * 75, -c * 95)
    V = np.column_stack([X.ravel(), Y.ravel(), 60 * np.sqrt(np.maximum(1 - (X / 80) ** 2 - (Y / 100) ** 2,
                                                                        0.05)).ravel()])[:N]
    ok = (lm >= 0) & (sfm.landmark_vertices >= 0)
    V[lm[ok]] = sfm.mean[sfm.landmark_vertices[ok]]
    F = []
    for i in range(side - 1):
        for j in range(side - 1):
            a, b, d, e = i * side + j, i * side + j + 1, (i + 1) * side + j, (i + 1) * side + j + 1
            if e < N:
                F += [[a, d, b], [b, d, e]]
    F = np.array(F, np.int32)

    def smooth(k):
        feats = np.column_stack([np.ones(N), V / 80, (V / 80) ** 2])
        return (feats @ rng.normal(0, 1, (feats.shape[1], 3 * k))).reshape(N, 3, k).reshape(3 * N, k)

    B, _ = np.linalg.qr(smooth(P) + 0.01 * rng.standard_normal((3 * N, P)))
    E, _ = np.linalg.qr(smooth(Q) + 0.01 * rng.standard_normal((3 * N, Q)))
    with h5py.File(path, "w") as f:
        f["shape/model/mean"] = V.ravel().astype(np.float32)
        f["shape/model/pcaBasis"] = B.astype(np.float32)
        f["shape/model/pcaVariance"] = np.geomspace(2000, 1, P).astype(np.float32)
        f["shape/representer/cells"] = F.T
        f["expression/model/mean"] = np.zeros(3 * N, np.float32)
        f["expression/model/pcaBasis"] = E.astype(np.float32)
        f["expression/model/pcaVariance"] = np.geomspace(300, 0.5, Q).astype(np.float32)
        f["color/model/mean"] = np.full(3 * N, 0.6, np.float32)


def landmarks(model, rng, size):
    a = rng.standard_normal(model.n_identity) * 0.7
    e = rng.standard_normal(model.n_expression) * 0.3 if model.expression_kind == "pca" else np.zeros(
        model.n_expression)
    lm = model.landmark_vertices
    ok = lm >= 0
    V = model.mean[lm[ok]] + (model.identity_basis.reshape(model.n_vertices, 3, -1)[lm[ok]] @ a)
    if model.n_expression:
        V = V + model.expression_basis.reshape(model.n_vertices, 3, -1)[lm[ok]] @ e
    R = rotation_from_euler(rng.uniform(-25, 25), rng.uniform(-10, 10), 0.0)
    cam = Camera(2.5, R, np.array(size) / 2)
    L = np.full((68, 2), np.nan)
    L[ok] = cam.project(V) + rng.normal(0, 1.0, (int(ok.sum()), 2))
    return L


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    d = os.environ.get("IGL_FACE_DATA")
    if not d:
        sys.exit("set IGL_FACE_DATA to the shared data folder")
    bfm_dir = Path(d) / "bfm"
    rng = np.random.default_rng(args.seed)
    sfm = igl_face.load_model("sfm")
    size = (1000, 1000)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model2017-1_bfm_nomouth.h5"
        write_synthetic_bfm2017(path, sfm, bfm_dir / "ibug_to_bfm2017-1_bfm_nomouth.txt", rng)
        t = time.perf_counter()
        bfm = igl_face.load_model(str(path))
        t_load = time.perf_counter() - t
    print(f"synthetic BFM 2017: {bfm.n_vertices} vertices, {bfm.n_identity} shape and {bfm.n_expression} "
          f"expression components; load {t_load:.2f} s")
    print()
    print("| model | fit median ms (wall) | fit median ms (CPU) | basis rows touched | full mesh build ms |")
    print("|---|---|---|---|---|")
    for name, model in (("sfm (3448 vertices)", sfm), ("bfm2017-sized (53490 vertices)", bfm)):
        Ls = [landmarks(model, rng, size) for _ in range(args.repeats + 1)]
        igl_face.fit(Ls[0], size, model=model)  # first fit builds the model's fit cache
        wall, cpu, build = [], [], []
        for L in Ls[1:]:
            t, c = time.perf_counter(), time.thread_time()
            r = igl_face.fit(L, size, model=model)
            cpu.append(time.thread_time() - c)
            wall.append(time.perf_counter() - t)
            t = time.perf_counter()
            r.vertices  # noqa: B018 - the full mesh, built once at the end
            build.append(time.perf_counter() - t)
        rows = fit_cache(model).vertices.size
        print(f"| {name} | {1e3 * np.median(wall):.1f} | {1e3 * np.median(cpu):.1f} "
              f"| {rows} of {model.n_vertices} | {1e3 * np.median(build):.1f} |")


if __name__ == "__main__":
    main()
