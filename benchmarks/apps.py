"""Mouth substitution on every ordered pair of the shared photos, and into a grey copy of one.

    IGL_FACE_DATA=../shared/data python benchmarks/apps.py [--carry both|yes|no]

For each pair, igl-face's ``swap_mouth`` against the seed's method in the same run on the same
fits and correspondence (the source's pixels pasted into the pixel mask without colour matching
and blended with OpenCV's ``seamlessClone``, normal clone). Columns, all inside the replaced
region unless said otherwise:

- seam: mean gradient magnitude (Sobel, Lab lightness) on the pixels within 1.5 px of the region's
  outline, divided by the same in the untouched target (goal <= 1.2; 1 = the seam is as busy as the
  photo was there)
- clip: pixels newly at 0 or the top value in any channel (the target was not) (goal 0)
- chroma: mean Lab chroma inside the region, for a grey target (goal < 2)
- dE: Lab delta-E (CIE76) between the mean colour of the region's border band (the 3 pixels just
  inside its outline) and the colour its surroundings have there, the untouched target's mean over
  the same band (goal < 3): a patch of another colour or tone shows here
- dE_io: delta-E between the means of the 3-pixel bands just inside and just outside the outline;
  ``dE0`` is the same in the untouched target (the photo's own change across that line)
- tex: mean |gradient(result) - gradient(source)| / mean |gradient(target) - gradient(source)|
  (below 1: the texture is closer to the source's than the target's was)
- outside: pixels changed outside the region (must be 0)
- ms: igl-face's whole swap on given fits (correspondence, colour match, blend), for orientation
  only: the seed's row reuses igl-face's correspondence, so its time is not comparable
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import igl_face
from igl_face.apps.mouth import swap_mouth
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import read_image
from igl_face.image.blend import to_lab

PHOTOS = {"image_0010": "image_0010.png", "einstein": "einstein.jpg", "takeo": "takeo.ppm"}
GREY = "image_0010 (grey)"


def lab(img: np.ndarray) -> np.ndarray:
    a = img.astype(np.float32)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    return to_lab(a[..., :3], 65535.0 if img.dtype == np.uint16 else 255.0)


def grad_mag(L: np.ndarray) -> np.ndarray:
    return np.hypot(cv2.Sobel(L, cv2.CV_32F, 1, 0), cv2.Sobel(L, cv2.CV_32F, 0, 1))


def grey_plane(img: np.ndarray) -> np.ndarray:
    a = img.astype(np.float32)
    return a if a.ndim == 2 else cv2.cvtColor(a[..., :3], cv2.COLOR_RGB2GRAY)


def grads(a: np.ndarray) -> np.ndarray:
    return np.dstack([cv2.Sobel(a, cv2.CV_32F, 1, 0), cv2.Sobel(a, cv2.CV_32F, 0, 1)])


def is_grey(img: np.ndarray) -> bool:
    return img.ndim == 2 or bool(np.array_equal(img[..., 0], img[..., 1])
                                 and np.array_equal(img[..., 1], img[..., 2]))


def measure(result: np.ndarray, target: np.ndarray, source_warp: np.ndarray, mask: np.ndarray) -> dict:
    k3 = np.ones((3, 3), np.uint8)
    m8 = mask.astype(np.uint8)
    ring = (cv2.dilate(m8, k3) > 0) & ~(cv2.erode(m8, k3) > 0)
    Lr, Lt = lab(result), lab(target)
    seam = float(grad_mag(Lr[..., 0])[ring].mean() / max(grad_mag(Lt[..., 0])[ring].mean(), 1e-9))
    top = 65535 if target.dtype == np.uint16 else 255
    r3, t3 = (a if a.ndim == 3 else a[..., None] for a in (result, target))
    at_bound = ((r3 == 0) & (t3 != 0)) | ((r3 == top) & (t3 != top))
    clip = int((at_bound.any(axis=2) & mask).sum())
    chroma = float(np.hypot(Lr[..., 1], Lr[..., 2])[mask].mean())
    inner_band = mask & ~(cv2.erode(m8, k3, iterations=3) > 0)
    outer_band = (cv2.dilate(m8, k3, iterations=3) > 0) & ~mask
    dE = float(np.linalg.norm(Lr[inner_band].mean(axis=0) - Lt[inner_band].mean(axis=0)))
    dE_io = float(np.linalg.norm(Lr[inner_band].mean(axis=0) - Lr[outer_band].mean(axis=0)))
    dE0 = float(np.linalg.norm(Lt[inner_band].mean(axis=0) - Lt[outer_band].mean(axis=0)))
    inner = cv2.erode(m8, k3) > 0
    g_out, g_tgt, g_src = (grads(grey_plane(a))[inner] for a in (result, target, source_warp))
    base = np.abs(g_tgt - g_src).mean()  # ~0 when the source is the target photo itself
    tex = float(np.abs(g_out - g_src).mean() / base) if base > 1.0 else float("nan")
    diff = (r3 != t3).any(axis=2)
    return {"seam": seam, "clip": clip, "chroma": chroma, "dE": dE, "dE_io": dE_io, "dE0": dE0, "tex": tex,
            "outside": int((diff & ~mask).sum())}


def seed_method(target: np.ndarray, pasted: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The seed's blend: 8-bit seamlessClone (normal clone) of the pasted pixels over the mask."""
    grey = target.ndim == 2
    c3 = np.repeat(pasted[:, :, None], 3, axis=2) if grey else pasted
    d3 = np.repeat(target[:, :, None], 3, axis=2) if grey else target
    m8 = mask.astype(np.uint8) * 255
    x, y, w, h = cv2.boundingRect(m8)
    res = cv2.seamlessClone(np.ascontiguousarray(c3), np.ascontiguousarray(d3), m8,
                            (x + w // 2, y + h // 2), cv2.NORMAL_CLONE)
    res = res[:, :, 0] if grey else res
    out = target.copy()
    out[mask] = res[mask]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--carry", choices=["both", "yes", "no"], default="both",
                    help="carry the source's expression (default: both ways)")
    args = ap.parse_args()
    data = os.environ.get("IGL_FACE_DATA")
    if not data:
        print("benchmarks/apps.py: set IGL_FACE_DATA to the shared data folder", file=sys.stderr)
        return 2
    faces = Path(data) / "faces"
    model = igl_face.load_model("sfm")
    photos = {}
    for name, f in PHOTOS.items():
        img = read_image(faces / f)
        lm = load_landmarks(faces / f"{name}.pts")
        photos[name] = (img, lm, igl_face.fit(lm, image_size=(img.shape[1], img.shape[0]), model=model))
    img, lm, fit = photos["image_0010"]
    photos[GREY] = (cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), lm, fit)
    pairs = [(s, t) for s in PHOTOS for t in [*PHOTOS, GREY] if s != t]
    carries = {"both": [True, False], "yes": [True], "no": [False]}[args.carry]
    cols = ["seam", "clip", "chroma", "dE", "dE_io", "dE0", "tex", "outside"]
    print(f"| source -> target | carry | method | {' | '.join(cols)} | ms |")
    print("|---|---|---|" + "---|" * (len(cols) + 1))
    worst = {"seam": 0.0, "clip": 0, "chroma": 0.0, "dE": 0.0, "outside": 0}
    for carry in carries:
        for s, t in pairs:
            si, sl, sf = photos[s]
            ti, tl, tf = photos[t]
            t0 = time.perf_counter()
            res = swap_mouth(si, sl, ti, tl, source_fit=sf, target_fit=tf, carry_expression=carry)
            ms = 1e3 * (time.perf_counter() - t0)
            raw = swap_mouth(si, sl, ti, tl, source_fit=sf, target_fit=tf, carry_expression=carry,
                             blend="none", match_colour=False)
            seed = seed_method(ti, raw.transferred, raw.mask)
            for method, out, mask, warp, dt in (("igl-face", res.image, res.mask, res.transferred, ms),
                                                 ("seed (seamlessClone)", seed, raw.mask, raw.transferred,
                                                  None)):
                m = measure(out, ti, warp, mask)
                if not is_grey(ti):
                    m["chroma"] = float("nan")
                cells = [f"{m[c]:.2f}" if isinstance(m[c], float) else str(m[c]) for c in cols]
                print(f"| {s} -> {t} | {'yes' if carry else 'no'} | {method} | {' | '.join(cells)} | "
                      f"{'-' if dt is None else f'{dt:.0f}'} |")
                if method == "igl-face":
                    for c in worst:
                        if np.isfinite(m[c]):
                            worst[c] = max(worst[c], m[c])
    print(f"\nworst over the igl-face rows: seam {worst['seam']:.2f} (goal <= 1.2), clipped {worst['clip']} "
          f"(goal 0), grey-target chroma {worst['chroma']:.2f} (goal < 2), border dE {worst['dE']:.2f} "
          f"(goal < 3), changed outside {worst['outside']} (must be 0)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
