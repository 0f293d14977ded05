"""Landmark detection benchmark: accuracy on the shared photos, faceless photos, robust fitting, speed.

    IGL_FACE_DATA=../shared/data python benchmarks/detect.py [--detector mediapipe] [--repeat 20]
        [--seeds 10] [--stat median|min]

Tables (errors are mean distances divided by the annotations' outer eye-corner distance):

1. detection: per shared photo, the error of the 68 mapped points against the annotations, overall,
   for the 51 inner points and per group (jaw, brows, nose, eyes, mouth). The 468 -> 68 table was
   derived from these same photos, so these are in-sample errors; ``derive_facemesh_mapping.py
   --leave-one-out`` prints each photo's errors under a table derived from the other two.
1b. the same, on each photo moved by 0-2 pixels (6 copies): mean and worst error, and spread.
2. fitting: per photo, the landmark error (the fitted model's projected landmarks against the
   annotations, over the points both fits give) of a fit to the annotations and of a fit to the
   detected landmarks (confidence weights, Huber loss), and their ratio (the issue's goal: <= 1.3);
   the ratio for each loss with the weights and for unweighted least squares; the inner points'
   errors alone.
3. faceless photos (a flat colour, noise, a shaded mesh rendering, the photos' own background):
   the number of faces found.
4. robust loss: 10% of the annotations (7 points) moved 30 px in random directions, ``--seeds``
   draws per photo; the fit's landmark error against the clean annotations, per loss.
5. speed: one 1280x1024 photo, one face (image_0010.png): the detector stage (letterbox,
   BlazeFace, decoding, suppression) and the mesh stage (crops, FaceMesh, the mirrored crop,
   back-projection), medians (or minima, ``--stat min``) of ``--repeat`` runs after a warm-up,
   against the baseline of the same run: the bare LiteRT invocations of the same models on the
   same tensors (``invoke`` only); and detect()'s CPU time (``time.process_time``), which other
   processes on a loaded machine do not inflate as they do the wall-clock times.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

import igl_face as ig
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import image_size, read_image
from igl_face.image.detection import create_detector, image_for_detection
from igl_face.registry import registry
from igl_face.testing.detector import faceless_images

PHOTOS = ("image_0010.png", "einstein.jpg", "takeo.ppm")
GROUPS = {"jaw": range(17), "brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48),
          "mouth": range(48, 68)}


def _err(points: np.ndarray, ann: np.ndarray) -> np.ndarray:
    e = np.linalg.norm(points - ann, axis=1) / np.linalg.norm(ann[36] - ann[45])
    return e


def _photos(data: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for n in PHOTOS:
        img = read_image(os.path.join(data, "faces", n))
        ann = load_landmarks(os.path.join(data, "faces", os.path.splitext(n)[0] + ".pts"))
        out[n] = (img, ann)
    return out


def accuracy(det: object, photos: dict) -> dict:
    print("1. detected landmarks vs annotations (mean distance / outer eye-corner distance)")
    print(f"{'photo':16s} {'faces':>5s} {'all 68':>7s} {'inner51':>7s} "
          + " ".join(f"{g:>6s}" for g in GROUPS))
    found = {}
    for n, (img, ann) in photos.items():
        faces = det.detect(img)
        if not faces:
            print(f"{n:16s} {0:5d}  no face")
            continue
        d = faces[0]
        e = _err(d.ibug68(), ann)
        found[n] = d
        print(f"{n:16s} {len(faces):5d} {e.mean():7.4f} {e[17:].mean():7.4f} "
              + " ".join(f"{e[list(ix)].mean():6.4f}" for ix in GROUPS.values()))
    return found


SHIFTS = ((0, 0), (1, 0), (2, 0), (0, 2), (1, 2), (2, 2))


def shifted(det: object, photos: dict) -> None:
    print("\n1b. the same photos moved by 0-2 pixels (padding the top and left edges; 6 copies): "
          "the error\n    of the landmarks moved back, mean and worst over the copies, and their "
          "spread (mean distance\n    to the copies' mean); a pipeline sensitive to its first crop "
          "shows it here")
    print(f"{'photo':16s} {'found':>5s} {'all mean':>8s} {'all max':>8s} {'in mean':>8s} {'in max':>8s} "
          f"{'spread':>7s}")
    for n, (img, ann) in photos.items():
        rgb = image_for_detection(img)
        eye = float(np.linalg.norm(ann[36] - ann[45]))
        got = []
        for dy, dx in SHIFTS:
            faces = det.detect(np.pad(rgb, ((dy, 0), (dx, 0), (0, 0)), mode="edge"))
            if faces:
                got.append(faces[0].ibug68() - [dx, dy])
        if not got:
            print(f"{n:16s} {0:5d}")
            continue
        e = np.array([_err(L, ann) for L in got])
        L = np.array(got)
        spread = float(np.linalg.norm(L - L.mean(0), axis=2).mean()) / eye
        print(f"{n:16s} {len(got):5d} {e.mean(1).mean():8.4f} {e.mean(1).max():8.4f} "
              f"{e[:, 17:].mean(1).mean():8.4f} {e[:, 17:].mean(1).max():8.4f} {spread:7.4f}")


def fitting(found: dict, photos: dict) -> None:
    print("\n2. fit landmark error vs annotations: a fit to the annotations, fits to the detected "
          "landmarks (the\n   detector's confidences as weights with each loss, and unweighted least "
          "squares), each as the\n   ratio detected / annotated; both fits are measured against the "
          "annotations over the same points\n   (every landmark the fit gives a model vertex: the inner "
          "ones and the outline side the yaw shows)")
    variants = {"w+squared": ("squared", True), "w+huber": ("huber", True),
                "w+tukey": ("tukey", True), "squared": ("squared", False)}
    print(f"{'photo':16s} {'annotated':>9s} {'detected':>9s} {'ratio':>6s} | "
          + " ".join(f"{v:>9s}" for v in variants) + f" | {'inner ann':>9s} {'inner det':>9s}")
    for n, d in found.items():
        img, ann = photos[n]
        size = image_size(img)
        ra = ig.fit(ann, size)
        fits = {v: ig.fit(d.ibug68(), size, loss=loss,
                          weights=d.ibug68_confidence() if w else None)
                for v, (loss, w) in variants.items()}
        ea = _err(ra.projected, ann)
        common = np.isfinite(ea)
        for r in fits.values():
            common &= np.isfinite(r.projected[:, 0])
        ed = {v: _err(r.projected, ann)[common].mean() for v, r in fits.items()}
        e0 = ea[common].mean()
        inner = common.copy()
        inner[:17] = False
        ei_a, ei_d = ea[inner].mean(), _err(fits["w+huber"].projected, ann)[inner].mean()
        print(f"{n:16s} {e0:9.4f} {ed['w+huber']:9.4f} {ed['w+huber'] / e0:6.2f} | "
              + " ".join(f"{ed[v] / e0:9.2f}" for v in variants)
              + f" | {ei_a:9.4f} {ei_d:9.4f}")


def faceless(det: object, photos: dict) -> None:
    print("\n3. photos without a face: faces found")
    imgs = dict(faceless_images())
    img, ann = photos["image_0010.png"]
    x1 = int(ann[:, 0].min()) - 150
    imgs["image_0010 background (left of the face)"] = np.ascontiguousarray(img[:, : max(x1, 64)])
    for what, im in imgs.items():
        print(f"  {what:44s} {len(det.detect(im))}")


def robust(photos: dict, seeds: int) -> None:
    print(f"\n4. robust loss: 7 of 68 annotations moved 30 px, {seeds} draws per photo; fit landmark "
          "error vs the clean annotations (mean over draws)")
    losses = ("squared", "huber", "tukey")
    print(f"{'photo':16s} {'clean':>7s} " + " ".join(f"{x:>8s}" for x in losses))
    for n, (img, ann) in photos.items():
        size = image_size(img)
        clean = np.nanmean(_err(ig.fit(ann, size).projected, ann))
        errs = {x: [] for x in losses}
        for s in range(seeds):
            rng = np.random.default_rng(s)
            bad = rng.choice(68, 7, replace=False)
            th = rng.uniform(0, 2 * np.pi, 7)
            L = ann.copy()
            L[bad] += 30.0 * np.column_stack([np.cos(th), np.sin(th)])
            for x in losses:
                errs[x].append(np.nanmean(_err(ig.fit(L, size, loss=x).projected, ann)))
        print(f"{n:16s} {clean:7.4f} " + " ".join(f"{np.mean(errs[x]):8.4f}" for x in losses))


def speed(det: object, photos: dict, repeat: int, stat: str = "median") -> None:
    from igl_face_plugins import detect_mediapipe as mp

    img, _ = photos["image_0010.png"]
    rgb = image_for_detection(img)
    print(f"\n5. speed, {img.shape[1]}x{img.shape[0]} photo, one face: {stat} of {repeat} runs, ms")
    det.detect(img)
    spec = mp.SHORT_RANGE
    box, kp, score = det.find_faces(rgb, spec)[0]

    def t(fn: object) -> float:
        fn()
        ts = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return 1e3 * (min(ts) if stat == "min" else statistics.median(ts))

    blaze = det._model(spec["file"])
    mesh = det._model(mp.MESH_FILE)
    x128 = np.zeros((128, 128, 3), np.float32)
    x192 = np.zeros((192, 192, 3), np.float32)
    t_det = t(lambda: det.find_faces(rgb, spec))
    t_mesh = t(lambda: det._mesh_detection(rgb, box, kp, score))
    t_all = t(lambda: det.detect(img))
    b_det = t(lambda: blaze(x128))
    # the passes this photo takes (they stop when the crop settles), the mirrored crop one more run
    runs = []
    face_mesh = det.face_mesh
    det.face_mesh = lambda rgb, A, flip=False: (runs.append(1 + flip), face_mesh(rgb, A, flip))[1]
    det._mesh_detection(rgb, box, kp, score)
    del det.face_mesh
    passes = sum(runs)
    b_mesh = t(lambda: [mesh(x192) for _ in range(passes)])
    cpu = []
    for _ in range(repeat):
        c0 = time.process_time()
        det.detect(img)
        cpu.append(time.process_time() - c0)
    c_all = 1e3 * (min(cpu) if stat == "min" else statistics.median(cpu))
    print(f"{'stage':28s} {'ours':>7s} {'invoke only':>11s} {'overhead':>8s}")
    print(f"{'detection (BlazeFace)':28s} {t_det:7.2f} {b_det:11.2f} {t_det - b_det:8.2f}")
    print(f"{f'mesh (FaceMesh x{passes})':28s} {t_mesh:7.2f} {b_mesh:11.2f} {t_mesh - b_mesh:8.2f}")
    print(f"{'detect() total':28s} {t_all:7.2f} {b_det + b_mesh:11.2f} {t_all - b_det - b_mesh:8.2f}")
    print(f"{'detect() CPU time':28s} {c_all:7.2f}   (the process's own time: what the detection costs "
          "when it has a core, whatever else runs)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--detector", default="mediapipe")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--stat", choices=("median", "min"), default="median",
                    help="timing statistic (min: least disturbed by other processes)")
    args = ap.parse_args(argv)
    data = os.environ.get("IGL_FACE_DATA")
    if not data:
        print("set IGL_FACE_DATA to the shared data folder", file=sys.stderr)
        return 2
    why = registry.get("detector", args.detector).unavailable()
    if why:
        print(f"detector {args.detector}: {why}", file=sys.stderr)
        return 2
    det = create_detector(args.detector)
    photos = _photos(data)
    t0 = time.perf_counter()
    det.detect(photos["image_0010.png"][0])
    print(f"first detect() in this process (loads the models): {1e3 * (time.perf_counter() - t0):.1f} ms\n")
    found = accuracy(det, photos)
    shifted(det, photos)
    fitting(found, photos)
    faceless(det, photos)
    robust(photos, args.seeds)
    if args.detector == "mediapipe":
        speed(det, photos, args.repeat, args.stat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
