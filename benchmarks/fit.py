"""Fitting benchmark: igl-face against eos-py (``eos.fitting.fit_shape_and_pose``), same process.

    IGL_FACE_DATA=/path/to/data python benchmarks/fit.py [--samples 200] [--repeats 20]

Prints markdown tables:

1. Real photos (``faces/``): median time per fit, the mean distance between each mapped
   landmark (49 inner and the chin) and the projection of its model vertex divided by the
   outer eye-corner distance (ibug 37-46), and the mean distance of the 16 outline landmarks to
   the outline of the projected fitted mesh (same normalisation).
2. Synthetic recovery: faces drawn from the model's identity prior, random pose (yaw within 40
   degrees, pitch 20, roll 15), the 50 mapped landmarks projected with Gaussian pixel noise; the
   mean per-vertex 3D error (mm) against the true shape, the same after a similarity alignment
   (Umeyama; the shape without its size, which one orthographic view leaves to the prior), and the
   median time; two bounds: the default stages given the true scale (rotation and translation
   from the default fit) or the whole true camera, held fixed.
3. Joint fitting: 1 to 5 views of one face; the mean per-vertex error of the identity shape.
4. Start-up: a fresh process's first fit (model loaded), with an empty numba cache and again
   with it filled, against the second fit.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np

import igl_face
import igl_face.data
from igl_face.fitting.camera import Camera, rotation_from_euler
from igl_face.fitting.landmarks import load_landmarks
from igl_face.fitting.stages import CameraStage
from igl_face.image import image_size, read_image

PHOTOS = ("image_0010", "einstein", "takeo")


def data_dir() -> Path:
    d = igl_face.data.data_dir()
    if d is None:
        sys.exit("set IGL_FACE_DATA to the data folder (sfm/, faces/)")
    return d


# ---- eos ------------------------------------------------------------------------------------
class Eos:
    def __init__(self, D: Path):
        import eos

        self.eos = eos
        sfm = D / "sfm"
        shape = eos.morphablemodel.load_model(str(sfm / "sfm_shape_3448.bin"))
        bs = eos.morphablemodel.load_blendshapes(str(sfm / "expression_blendshapes_3448.bin"))
        self.model = eos.morphablemodel.MorphableModel(
            shape.get_shape_model(), bs, color_model=eos.morphablemodel.PcaModel(),
            vertex_definitions=None, texture_coordinates=shape.get_texture_coordinates())
        self.mapper = eos.core.LandmarkMapper(str(sfm / "ibug_to_sfm.txt"))
        self.edges = eos.morphablemodel.load_edge_topology(str(sfm / "sfm_3448_edge_topology.json"))
        self.contour_lms = eos.fitting.ContourLandmarks.load(str(sfm / "ibug_to_sfm.txt"))
        self.model_contour = eos.fitting.ModelContour.load(str(sfm / "sfm_model_contours.json"))

    def fit(self, L: np.ndarray, size: tuple[int, int], contour: bool = True):
        eos = self.eos
        lms = [eos.core.Landmark(str(i + 1), [float(x), float(y)])
               for i, (x, y) in enumerate(L) if np.isfinite(x)]
        w, h = size
        if contour:
            mesh, pose, _, _ = eos.fitting.fit_shape_and_pose(
                self.model, lms, self.mapper, w, h, self.edges, self.contour_lms, self.model_contour)
        else:
            mesh, pose, _, _ = eos.fitting.fit_shape_and_pose(self.model, lms, self.mapper, w, h)
        V = np.asarray(mesh.vertices, np.float64)
        C = np.asarray(eos.fitting.get_3x4_affine_camera_matrix(pose, w, h), np.float64)
        return V, (lambda P: P @ C[:2, :3].T + C[:2, 3])


# ---- metrics --------------------------------------------------------------------------------
def outline_distance(xy: np.ndarray, F: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance of each of ``pts (k,2)`` to the outline of the projected mesh ``xy (n,2)``, ``F``."""
    lo = np.floor(np.minimum(xy.min(0), pts.min(0))) - 4
    sub = 4.0
    q = np.round((xy - lo) * sub).astype(np.int32)
    size = (np.ceil((np.maximum(xy.max(0), pts.max(0)) - lo) * sub) + 8).astype(int)
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(mask, list(q[F]), 255)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=len)[:, 0, :].astype(np.float64) / sub + lo
    a, b = c, np.roll(c, -1, axis=0)
    ab = b - a
    t = np.clip(((pts[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    d = np.linalg.norm(pts[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1)
    return d.min(1)


def photo_metrics(model, L, V, project):
    lm = model.landmark_vertices
    mapped = np.flatnonzero((lm >= 0) & np.isfinite(L[:, 0]))
    eye = float(np.linalg.norm(L[36] - L[45]))
    err = np.linalg.norm(project(V[lm[mapped]]) - L[mapped], axis=1).mean() / eye
    contour = np.r_[0:8, 9:17]
    cd = outline_distance(project(V), model.faces, L[contour]).mean() / eye
    return err, cd


def median_time(f, repeats):
    """Median (wall, CPU) seconds per call; CPU time (this thread) is robust to other load."""
    f()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.thread_time()
        f()
        cpu.append(time.thread_time() - c)
        wall.append(time.perf_counter() - t)
    return float(np.median(wall)), float(np.median(cpu))


# ---- synthetic ------------------------------------------------------------------------------
def random_camera(rng, size, scale):
    R = rotation_from_euler(rng.uniform(-40, 40), rng.uniform(-20, 20), rng.uniform(-15, 15))
    t = np.array(size, float) / 2 + rng.normal(0, 10, 2)
    return Camera(scale, R, t)


def synthetic_view(model, V, rng, size, scale, noise):
    cam = random_camera(rng, size, scale)
    lm = model.landmark_vertices
    L = np.full((68, 2), np.nan)
    m = lm >= 0
    L[m] = cam.project(V[lm[m]]) + rng.normal(0, noise, (int(m.sum()), 2))
    return L, cam


class GivenCamera(CameraStage):
    """A camera stage returning a given camera (the synthetic table's bounds; not a registered plugin)."""

    name = "given"
    schema: ClassVar[dict] = {}

    def __init__(self, camera=None):
        self.camera = camera

    def run(self, state):
        return state.replace(camera=self.camera)


def aligned_error(A, B):
    """Mean distance of ``A (n,3)`` to ``B (n,3)`` after the similarity transform of ``A`` that best
    fits ``B`` (Umeyama 1991): the shape's error without its size."""
    a, b = A - A.mean(0), B - B.mean(0)
    U, S, Vt = np.linalg.svd(a.T @ b)
    d = np.array([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    s = (S * d).sum() / (a * a).sum()
    return float(np.linalg.norm(s * (a @ (U * d) @ Vt) - b, axis=1).mean())


FIRST_FIT = """
import time, igl_face
from igl_face.fitting.landmarks import load_landmarks
m = igl_face.load_model("sfm")
L = load_landmarks({pts!r})
t = time.perf_counter(); igl_face.fit(L, (1280, 1024), model=m); t1 = time.perf_counter()
igl_face.fit(L, (1280, 1024), model=m); t2 = time.perf_counter()
print(t1 - t, t2 - t1)
"""


def first_fit_times(D: Path) -> list[tuple[str, float, float]]:
    """``(cache state, first fit s, second fit s)`` in fresh processes sharing one empty cache."""
    code = FIRST_FIT.format(pts=str(D / "faces" / "image_0010.pts"))
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("empty numba cache", "warm numba cache"):
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                               check=True)
            first, second = (float(v) for v in r.stdout.split())
            out.append((label, first, second))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200, help="synthetic faces")
    ap.add_argument("--repeats", type=int, default=20, help="timed fits per photo")
    ap.add_argument("--noise", type=float, default=3.0, help="synthetic landmark noise, pixels")
    ap.add_argument("--scale", type=float, default=1.4, help="synthetic pixels per mm")
    ap.add_argument("--subjects", type=int, default=40, help="faces for the joint-fitting table")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-eos", action="store_true")
    args = ap.parse_args(argv)
    D = data_dir()
    model = igl_face.load_model("sfm")
    eos = None if args.no_eos else Eos(D)
    variants = [("igl-face model-contour", {"contour": "model-contour"}),
                ("igl-face model-contour, noise 0.02", {"contour": "model-contour", "noise": 0.02}),
                ("igl-face convex-hull", {"contour": "convex-hull"}),
                ("igl-face no contour", {"contour": "none"}),
                ("igl-face seed (convex-hull, no refine)", {"contour": "convex-hull", "refine": None})]

    print("## Real photos\n")
    print("| photo | method | median ms/fit (wall) | (CPU) | landmark error / eye dist "
          "| outline dist / eye dist |")
    print("|---|---|---:|---:|---:|---:|")
    rows: dict[str, list] = {}
    for name in PHOTOS:
        L = load_landmarks(D / "faces" / f"{name}.pts")
        img = next(p for p in (D / "faces").glob(f"{name}.*") if p.suffix != ".pts")
        size = image_size(read_image(img))
        for label, opts in variants:
            r = igl_face.fit(L, size, model=model, **opts)
            t = median_time(lambda L=L, size=size, opts=opts: igl_face.fit(L, size, model=model, **opts),
                            args.repeats)
            e, c = photo_metrics(model, L, r.vertices, r.camera.project)
            rows.setdefault(label, []).append((*t, e, c))
            print(f"| {name} | {label} | {1e3 * t[0]:.2f} | {1e3 * t[1]:.2f} | {e:.4f} | {c:.4f} |")
        if eos is not None:
            V, proj = eos.fit(L, size)
            t = median_time(lambda L=L, size=size: eos.fit(L, size), max(3, args.repeats // 4))
            e, c = photo_metrics(model, L, V, proj)
            rows.setdefault("eos-py", []).append((*t, e, c))
            print(f"| {name} | eos-py fit_shape_and_pose | {1e3 * t[0]:.2f} | {1e3 * t[1]:.2f} | {e:.4f} "
                  f"| {c:.4f} |")
    print("\n| method | median ms/fit (wall) | (CPU) | mean landmark error | mean outline dist "
          "| landmark error vs eos |")
    print("|---|---:|---:|---:|---:|---:|")
    ref = np.mean([x[2] for x in rows["eos-py"]]) if "eos-py" in rows else np.nan
    for label, v in rows.items():
        a = np.array(v)
        print(f"| {label} | {1e3 * np.median(a[:, 0]):.2f} | {1e3 * np.median(a[:, 1]):.2f} "
              f"| {a[:, 2].mean():.4f} | {a[:, 3].mean():.4f} | {a[:, 2].mean() / ref:.2f}x |")

    print(f"\n## Synthetic recovery ({args.samples} faces, noise {args.noise} px, {args.scale} px/mm)\n")
    rng = np.random.default_rng(args.seed)
    size = (800, 800)
    synth = (("igl-face", {}), ("igl-face noise 0.02", {"noise": 0.02}),
             ("igl-face seed (no refine)", {"refine": None}))
    bounds = ("bound: true scale, pose of the default fit", "bound: true camera held fixed")
    errs: dict[str, list] = {label: [] for label in [*(lb for lb, _ in synth), "eos-py", *bounds]}
    aligned: dict[str, list] = {k: [] for k in errs}
    times: dict[str, list] = {k: [] for k in errs}
    for _ in range(args.samples):
        a = rng.standard_normal(model.n_identity)
        V = model.shape(a)
        L, cam = synthetic_view(model, V, rng, size, args.scale, args.noise)
        for label, opts in synth:
            t = time.thread_time()
            r = igl_face.fit(L, size, model=model, **opts)
            times[label].append(time.thread_time() - t)
            errs[label].append(np.linalg.norm(r.vertices - V, axis=1).mean())
            aligned[label].append(aligned_error(r.vertices, V))
            if label == "igl-face":
                c = r.camera
        if eos is not None:
            t = time.thread_time()
            Ve, _ = eos.fit(L, size, contour=False)
            times["eos-py"].append(time.thread_time() - t)
            errs["eos-py"].append(np.linalg.norm(Ve - V, axis=1).mean())
            aligned["eos-py"].append(aligned_error(Ve, V))
        # what a better camera estimate could reach: the default stages given the true scale (the
        # default fit's rotation and translation), or the whole true camera, held fixed
        for label, given in zip(bounds, (Camera(cam.scale, c.rotation, c.translation), cam), strict=True):
            t = time.thread_time()
            r = igl_face.fit(L, size, model=model, camera=GivenCamera(given), refine=None, max_iterations=20)
            times[label].append(time.thread_time() - t)
            errs[label].append(np.linalg.norm(r.vertices - V, axis=1).mean())
            aligned[label].append(aligned_error(r.vertices, V))
    print("| method | mean 3D error (mm) | median 3D error (mm) | median CPU ms/fit | error vs eos "
          "| aligned 3D error (mm) | aligned vs eos |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    ref = np.mean(errs["eos-py"]) if errs["eos-py"] else np.nan
    ref_a = np.mean(aligned["eos-py"]) if aligned["eos-py"] else np.nan
    for label, e in errs.items():
        if e:
            ea = np.mean(aligned[label])
            print(f"| {label} | {np.mean(e):.3f} | {np.median(e):.3f} | {1e3 * np.median(times[label]):.2f} "
                  f"| {np.mean(e) / ref:.2f}x | {ea:.3f} | {ea / ref_a:.2f}x |")
    prior = np.mean([np.linalg.norm(model.shape(rng.standard_normal(model.n_identity)) - model.mean,
                                    axis=1).mean() for _ in range(200)])
    print(f"\n(the mean shape's own error against prior samples: {prior:.3f} mm)")

    print(f"\n## Joint fitting ({args.subjects} faces, noise {args.noise} px)\n")
    print("| views | mean identity error (mm) |")
    print("|---:|---:|")
    rng = np.random.default_rng(args.seed + 1)
    res = {v: [] for v in range(1, 6)}
    for _ in range(args.subjects):
        a = rng.standard_normal(model.n_identity)
        V = model.shape(a)
        Ls = [synthetic_view(model, V, rng, size, args.scale, args.noise)[0] for _ in range(5)]
        for nv in range(1, 6):
            r = igl_face.fit_multi(Ls[:nv], [size] * nv, model=model)
            res[nv].append(np.linalg.norm(model.shape(r.identity) - V, axis=1).mean())
    for nv, e in res.items():
        print(f"| {nv} | {np.mean(e):.3f} |")

    print("\n## Start-up (fresh process, model loaded, image_0010)\n")
    print("| cache | first fit (s) | second fit (ms) |")
    print("|---|---:|---:|")
    for label, first, second in first_fit_times(D):
        print(f"| {label} | {first:.3f} | {1e3 * second:.2f} |")


if __name__ == "__main__":
    main()
