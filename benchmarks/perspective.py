"""Perspective camera benchmark: 3D shape error of fits to pinhole views at 40 cm, 1 m and 3 m.

    IGL_FACE_DATA=../shared/data python benchmarks/perspective.py [--samples 40] [--seed 0]

Synthetic faces: identity and expression drawn from the Surrey Face Model's prior (expression
weights uniform in [0, 0.5]), random pose (yaw within 30 degrees, pitch 15, roll 10), seen by a
pinhole camera with a 35 mm equivalent focal length of 35 mm on a 1000 x 1000 image, the face
centred, at the given distance; the 50 mapped landmarks are projected, the 16 outline landmarks
put on the silhouette (the projected face's convex hull), and all get Gaussian noise of 1.5% of
the projected outer eye-corner distance (``--noise``). Every fit uses the default stages except the
camera: ``scaled-orthographic`` (the default), ``perspective`` told the true focal length (as from
EXIF) and ``perspective`` estimating it under its prior; ``--fit-noise`` tells every fit the
noise level (default: the stages' own 3% of the eye distance). Two more rows bound what a better
camera estimate could reach: ``perspective`` started at the true camera (true focal length held,
then the usual stages: no better than the closed-form start means the gap is the estimator's, not
the optimiser's; with outline landmarks the end point depends on the start through the contour
correspondences, without them it is the same, see tests/test_perspective.py), and the true camera held fixed
(no camera stage, no refinement: the shape given the exact pose, distance and focal length, which
no estimator from the landmarks alone can know, since distance and face size are confounded up to
the foreshortening). Printed: the mean per-vertex 3D error (mm) against the true shape in model
space (so face size counts), the same after a similarity alignment of the fitted shape to the true
one (Umeyama; shape alone), both as ratios to the scaled orthographic fit's on the same faces, the
median ratio of the estimated focal length to the true one, and the median fit time; last, the
scaled orthographic error at 3 m over that at 40 cm on the same faces, the most that removing its
foreshortening error (a better camera alone) could gain at 40 cm.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import ClassVar

import cv2
import numpy as np

import igl_face
from igl_face.fitting.camera import rotation_from_euler
from igl_face.fitting.perspective import PerspectiveCamera, focal_from_35mm
from igl_face.fitting.stages import CameraStage

SIZE = (1000, 1000)
F35 = 35.0


def view(model, rng, distance, noise, outline):
    a = rng.standard_normal(model.n_identity)
    e = rng.uniform(0.0, 0.5, model.n_expression)
    V = model.shape(a, e)
    R = rotation_from_euler(rng.uniform(-30, 30), rng.uniform(-15, 15), rng.uniform(-10, 10))
    f = focal_from_35mm(F35, SIZE)
    cam = PerspectiveCamera(R, [rng.normal(0, 5), rng.normal(0, 5), distance], f, np.array(SIZE) / 2)
    lm = model.landmark_vertices
    ok = lm >= 0
    L = np.full((68, 2), np.nan)
    L[ok] = cam.project(V[lm[ok]])
    if outline:
        # ibug 1-8 / 10-17 on the true silhouette: the point of the projected face's convex hull
        # nearest to every other contour candidate's projection, as a detector would mark them
        xy = cam.project(V)
        hull = xy[cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()]
        for i, side in zip((np.arange(8), np.arange(9, 17)), (model.contour_right, model.contour_left),
                           strict=True):
            picks = side[np.linspace(0, side.size - 1, 8).round().astype(int)]
            order = picks if side is model.contour_right else picks[::-1]
            for j, v in zip(i, order, strict=True):
                L[j] = hull[np.argmin(np.linalg.norm(hull - xy[v], axis=1))]
    have = np.isfinite(L[:, 0])
    eye = np.linalg.norm(L[36] - L[45])
    L[have] += rng.normal(0, noise * eye, (int(have.sum()), 2))
    return V, L, f, cam


class GivenCamera(CameraStage):
    """A camera stage that returns a given camera (the benchmark's bounds; not a registered plugin)."""

    name = "given"
    schema: ClassVar[dict] = {}

    def __init__(self, camera=None):
        self.camera = camera

    def run(self, state):
        return state.replace(camera=self.camera)


def aligned_error(A, B):
    """Mean distance of ``A (n,3)`` to ``B (n,3)`` after the similarity transform of ``A`` that best
    fits ``B`` (Umeyama 1991)."""
    a, b = A - A.mean(0), B - B.mean(0)
    U, S, Vt = np.linalg.svd(a.T @ b)
    d = np.array([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    s = (S * d).sum() / (a * a).sum()
    return float(np.linalg.norm(s * (a @ (U * d) @ Vt) - b, axis=1).mean())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=0.015, help="landmark noise, fraction of the eye distance")
    ap.add_argument("--no-outline", action="store_true", help="leave out the 16 outline landmarks")
    ap.add_argument("--fit-noise", type=float, default=None,
                    help="the noise level the fits assume (default: each stage's own, 0.03)")
    args = ap.parse_args(argv)
    if not os.environ.get("IGL_FACE_DATA"):
        sys.exit("set IGL_FACE_DATA to the shared data folder")
    model = igl_face.load_model("sfm")
    print("| distance | camera | 3D error mm | vs scaled-orthographic | aligned 3D error mm "
          "| vs scaled-orthographic | focal / true (median) | fit ms (median) |")
    print("|---|---|---|---|---|---|---|---|")
    so = {}
    for distance in (400.0, 1000.0, 3000.0):
        rng = np.random.default_rng(args.seed)
        cases = [view(model, rng, distance, args.noise, not args.no_outline) for _ in range(args.samples)]
        variants = {
            "scaled-orthographic": lambda f, c: {"camera": "scaled-orthographic"},
            "perspective, focal from EXIF": lambda f, c: {"camera": ("perspective", {"focal_px": f})},
            "perspective, focal estimated": lambda f, c: {"camera": "perspective"},
            "bound: perspective started at the true camera": lambda f, c: {"camera": GivenCamera(c)},
            "bound: true camera held fixed": lambda f, c: {"camera": GivenCamera(c), "refine": None,
                                                           "max_iterations": 20},
        }
        errs, aligned, focal, times = {}, {}, {}, {}
        for name, spec in variants.items():
            e, ea, fr, t = [], [], [], []
            for V, L, f, cam in cases:
                t0 = time.perf_counter()
                r = igl_face.fit(L, SIZE, model=model, noise=args.fit_noise, **spec(f, cam))
                t.append(time.perf_counter() - t0)
                e.append(np.linalg.norm(r.vertices - V, axis=1).mean())
                ea.append(aligned_error(r.vertices, V))
                fr.append(getattr(r.camera, "focal", np.nan) / f)
            errs[name], aligned[name], focal[name], times[name] = np.array(e), np.array(ea), fr, np.median(t)
        base, base_a = errs["scaled-orthographic"].mean(), aligned["scaled-orthographic"].mean()
        so[distance] = (base, base_a)
        for name in variants:
            m, ma = errs[name].mean(), aligned[name].mean()
            fm = np.median(focal[name])
            fs = "-" if np.isnan(fm) else f"{fm:.3f}"
            print(f"| {distance / 1000:.1f} m | {name} | {m:.3f} | {m / base:.3f} | {ma:.3f} "
                  f"| {ma / base_a:.3f} | {fs} | {1e3 * times[name]:.1f} |")
    # the same faces and landmark noise (relative to the eye distance) at every distance: the scaled
    # orthographic fit's error at 3 m over its error at 40 cm is what removing all of its
    # foreshortening error would give, the most a better camera alone can gain at 40 cm
    (f0, a0), (f3, a3) = so[400.0], so[3000.0]
    print(f"\nscaled-orthographic at 3 m / at 0.4 m on the same faces: {f3 / f0:.3f} "
          f"(aligned {a3 / a0:.3f})")


if __name__ == "__main__":
    main()
