"""Texture-extraction benchmark: igl-face's ``extract_texture`` against eos-py's, same process.

    IGL_FACE_DATA=../shared/data python benchmarks/texture.py [--repeats 15] [--seed 0]

A synthetic face (identity drawn from the model's prior, a slight expression) carries a known
texture: a smooth colour ramp in ``(u, v)`` under a checkerboard of 16 x 16 squares, so that both
a wrong surface point and a blurred or aliased sample cost error. The face is rendered with the
project's rasteriser (3 x 3 supersampling) over a noise background at a known pose; its 50 mapped
landmarks are projected with 1.5 px Gaussian noise; the face is fitted with the default
``igl_face.fit``; then both extractors run on the same fitted mesh and camera (eos's scaled
orthographic camera is estimated from our camera's projections of the fitted vertices, which
reproduces it exactly) and the same photo.

Table 1, per pose and face size, on the fitted geometry and (to isolate the sampling) on the
true shape and camera: the mean absolute colour error (8-bit RGB units, averaged over
channels) against the known texture over the texels the true face shows under 60 degrees (visible
in the render and facing the camera within 60 degrees), for the texels each extractor fills, and
the fraction of those texels it fills; the same over the texels both fill. Table 2: median time per
extraction, wall and CPU (every thread of the process: eos-py may use several), at 512 and
1024 texels, and the ratio to eos-py.
Table 3: two photos of one face, frontal and a 70-degree profile, fitted jointly; the coverage of
the model's texture layout (texels with alpha > 0) per photo and merged, and the merged texture's
error over the texels that either photo shows under 60 degrees.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import types
from pathlib import Path

import numpy as np

import igl_face
from igl_face.fitting.camera import Camera, rotation_from_euler
from igl_face.fitting.texture import extract_texture, merge_textures, render_texture, texture_coverage


def data_dir() -> Path:
    d = os.environ.get("IGL_FACE_DATA")
    if not d:
        sys.exit("set IGL_FACE_DATA to the shared data folder")
    return Path(d)


def known_texture(size: int) -> np.ndarray:
    """``(size,size,3) uint8``: a colour ramp in (u, v) under a 16 x 16 checkerboard."""
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, c)
    check = ((np.floor(u * 16) + np.floor(v * 16)) % 2) * 2 - 1
    rgb = np.stack([0.25 + 0.5 * u, 0.25 + 0.5 * v, 0.5 + 0.0 * u], axis=2) + 0.18 * check[:, :, None]
    return np.clip(np.rint(255 * rgb), 0, 255).astype(np.uint8)


def median_time(f, repeats):
    f()
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        f()
        cpu.append(time.process_time() - c)
        wall.append(time.perf_counter() - t)
    return float(np.median(wall)), float(np.median(cpu))


class EosTexture:
    def __init__(self, model):
        import eos

        self.eos = eos
        self.model = model

    def mesh(self, V):
        m = self.eos.core.Mesh()
        m.vertices = [np.asarray(p, np.float32) for p in V]
        m.tvi = [list(map(int, f)) for f in self.model.faces]
        m.texcoords = [np.asarray(t, np.float32) for t in self.model.texcoords]
        return m

    def params(self, V, cam: Camera, size):
        """eos's rendering parameters of our camera, estimated from its exact projections."""
        eos = self.eos
        idx = np.linspace(0, len(V) - 1, 400).astype(int)
        xy = cam.project(V[idx])
        img_pts = [np.asarray(p, np.float32).reshape(2, 1) for p in xy]
        mdl_pts = [np.asarray([*p, 1.0], np.float32).reshape(4, 1) for p in V[idx]]
        p = eos.fitting.estimate_orthographic_projection_linear(img_pts, mdl_pts, True, size[1])
        rp = eos.fitting.RenderingParameters(p, size[0], size[1])
        C = np.asarray(eos.fitting.get_3x4_affine_camera_matrix(rp, size[0], size[1]), np.float64)
        err = np.abs(V @ C[:2, :3].T + C[:2, 3] - cam.project(V)).max()
        assert err < 0.05, f"eos camera differs from ours by {err:.3f} px"
        return rp

    def extract(self, mesh, rp, rgba, size):
        return np.asarray(self.eos.render.extract_texture(mesh, rp, rgba, size))


def synthetic_photo(model, V, cam, size, texture, rng):
    w, h = size
    bg = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    img, _ = render_texture(V, model.faces, model.texcoords, texture, cam, size, background=bg)
    return img


def landmarks(model, V, cam, rng, noise):
    lm = model.landmark_vertices
    L = np.full((68, 2), np.nan)
    m = lm >= 0
    L[m] = cam.project(V[lm[m]]) + rng.normal(0, noise, (int(m.sum()), 2))
    return L


def truth_mask(model, V, cam, img, size_tex, angle=60.0):
    """Texels the true face shows within ``angle`` degrees (visible and facing the camera)."""
    size = (img.shape[1], img.shape[0])
    truth = types.SimpleNamespace(model=model, vertices=V, camera=cam, image_size=size)
    t = extract_texture(truth, img, size=size_tex, max_angle=angle, ramp=1e-3, padding=0)
    return t[:, :, 3] > 0


def texel_error(tex, gt, mask):
    fill = mask & (tex[:, :, 3] > 0)
    err = np.abs(tex[:, :, :3].astype(float) - gt.astype(float)).mean(2)
    return float(err[fill].mean()) if fill.any() else float("nan"), float(fill.sum() / mask.sum()), fill, err


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="timed extractions per size")
    ap.add_argument("--noise", type=float, default=1.5, help="landmark noise, pixels")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", metavar="DIR", help="write the photos and textures of table 1 here")
    args = ap.parse_args(argv)
    data_dir()
    model = igl_face.load_model("sfm")
    eos = EosTexture(model)
    rng = np.random.default_rng(args.seed)
    a = rng.standard_normal(model.n_identity) * 0.8
    e = np.zeros(model.n_expression)
    e[3] = 0.3
    V = model.shape(a, e)
    gt = known_texture(1024)
    size = (800, 800)
    poses = [("frontal", 0, 0, 2.4), ("yaw 30", 30, -5, 2.4), ("yaw 60", 60, 5, 2.4),
             ("frontal, small face (0.6 px/mm)", 0, 0, 0.6), ("yaw 30, small face", -30, 0, 0.6)]
    print("| pose | extractor | mean texel error (of 255) | filled | error on common texels |")
    print("|---|---|---|---|---|")
    keep = None
    for name, yaw, pitch, scale in poses:
        cam = Camera(scale, rotation_from_euler(yaw, pitch, 3.0), [400.0, 410.0])
        img = synthetic_photo(model, V, cam, size, gt, rng)
        r = igl_face.fit(landmarks(model, V, cam, rng, args.noise), size, model=model)
        mask = truth_mask(model, V, cam, img, 1024)
        ours = extract_texture(r, img, size=1024)
        rgba = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])
        mesh = eos.mesh(np.asarray(r.vertices))
        rp = eos.params(np.asarray(r.vertices), r.camera, size)
        theirs = eos.extract(mesh, rp, rgba, 1024)
        rows = [("fitted", ours, theirs)]
        truth = types.SimpleNamespace(model=model, vertices=V, camera=cam, image_size=size)
        rows.append(("true shape and camera", extract_texture(truth, img, size=1024),
                     eos.extract(eos.mesh(V), eos.params(V, cam, size), rgba, 1024)))
        for geo, o, t in rows:
            eo, fo, fill_o, err_o = texel_error(o, gt, mask)
            ee, fe, fill_e, err_e = texel_error(t, gt, mask)
            both = fill_o & fill_e
            print(f"| {name}, {geo} | igl-face | {eo:.2f} | {100 * fo:.1f}% | {err_o[both].mean():.2f} |")
            print(f"| {name}, {geo} | eos-py | {ee:.2f} | {100 * fe:.1f}% | {err_e[both].mean():.2f} |")
        if args.save:
            out = Path(args.save)
            out.mkdir(parents=True, exist_ok=True)
            from igl_face.image import write_image

            tag = name.split(",")[0].replace(" ", "_") + f"_{scale}"
            write_image(out / f"photo_{tag}.png", img)
            write_image(out / f"igl_{tag}.png", ours)
            write_image(out / f"eos_{tag}.png", theirs)
        if name == "yaw 30":
            keep = (r, img, rgba, mesh, rp)

    r, img, rgba, mesh, rp = keep
    print()
    print("| texture size | extractor | wall ms | CPU ms (process) | CPU vs eos-py |")
    print("|---|---|---|---|---|")
    for n in (512, 1024):
        extract_texture(r, img, size=n)  # the UV layout of this size, rasterised once per model
        ti = median_time(lambda n=n: extract_texture(r, img, size=n), args.repeats)
        te = median_time(lambda n=n: eos.extract(mesh, rp, rgba, n), max(3, args.repeats // 3))
        print(f"| {n} | eos-py extract_texture | {1e3 * te[0]:.1f} | {1e3 * te[1]:.1f} | 1.00 |")
        print(f"| {n} | igl-face extract_texture | {1e3 * ti[0]:.1f} | {1e3 * ti[1]:.1f} "
              f"| {ti[1] / te[1]:.3f} |")
    from igl_face.fitting.texture import _LAYOUTS

    _LAYOUTS.clear()
    t = time.perf_counter()
    extract_texture(r, img, size=1024)
    print(f"| 1024 | igl-face, first call for the model (rasterises the UV layout) | "
          f"{1e3 * (time.perf_counter() - t):.1f} | | |")

    print()
    print("| photos | coverage of the texture layout | merged error over texels seen under 60 degrees |")
    print("|---|---|---|")
    cams = [Camera(2.0, rotation_from_euler(0.0, 0.0, 0.0), [400.0, 410.0]),
            Camera(2.0, rotation_from_euler(70.0, 0.0, 0.0), [400.0, 410.0])]
    imgs = [synthetic_photo(model, V, c, size, gt, rng) for c in cams]
    Ls = [landmarks(model, V, c, rng, args.noise) for c in cams]
    mr = igl_face.fit_multi(Ls, [size, size], model=model)
    pairs = [extract_texture(v, im, return_weight=True) for v, im in zip(mr.views, imgs, strict=True)]
    texs, wts = [p[0] for p in pairs], [p[1] for p in pairs]
    merged = merge_textures(texs, wts)
    masks = [truth_mask(model, model.shape(a, e), c, im, 1024) for c, im in zip(cams, imgs, strict=True)]
    union = masks[0] | masks[1]
    rows = (("frontal", texs[0]), ("profile (yaw 70)", texs[1]), ("frontal + profile, merged", merged))
    for label, t in rows:
        err, fill, _, _ = texel_error(t, gt, union)
        print(f"| {label} | {100 * texture_coverage(t, model):.1f}% | {err:.2f} (fills {100 * fill:.1f}%) |")
    if args.save:
        from igl_face.image import write_image

        write_image(Path(args.save) / "merged.png", merged)
        for k, t in enumerate(texs):
            write_image(Path(args.save) / f"multi_{k}.png", t)
            write_image(Path(args.save) / f"multi_photo_{k}.png", imgs[k])


if __name__ == "__main__":
    main()
