"""``igl-face swap-mouth`` and ``igl-face edit``: the two photo applications."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.cli.params import plugin_params
from igl_face.errors import HandleError, IglFaceError, PluginError
from igl_face.files import refuse_overwrite, write_text


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "swap-mouth", help="put the mouth of one face photo into another",
        description="Fit the model to both photos and replace the target's mouth region by the "
                    "source's mouth (same surface points), Poisson-blended. Writes OUT and OUT.json "
                    "(which region was replaced).",
    )
    p.add_argument("--source", required=True, metavar="IMG", help="photo the mouth comes from")
    p.add_argument("--source-landmarks", required=True, metavar="PTS", help="its 68 ibug landmarks")
    p.add_argument("--target", required=True, metavar="IMG", help="photo whose mouth is replaced")
    p.add_argument("--target-landmarks", required=True, metavar="PTS", help="its 68 ibug landmarks")
    p.add_argument("--out", required=True, metavar="OUT.png", help="the result (target's size and mode)")
    p.add_argument("--preview", metavar="PATH", help="also write a before/after picture")
    p.add_argument("--no-expression", action="store_true",
                   help="keep the target's mouth expression (by default the source's is carried over)")
    p.add_argument("--blend", default="poisson", choices=["poisson", "mixed", "none"],
                   help="seam blending (default: poisson)")
    p.add_argument("--margin", type=float, default=0.2,
                   help="region margin around the mouth, fraction of the mouth width (default 0.2)")
    p.add_argument("--model", default="sfm", help="morphable model name or .npz file (default: sfm)")
    p.set_defaults(func=run_swap_mouth)

    e = sub.add_parser(
        "edit", help="edit a face photo by dragging points of the face",
        description="Fit the model, turn each drag into a surface-point handle, deform the fitted "
                    "mesh with a deformer plugin and warp the photo by the mesh's motion.",
    )
    e.add_argument("--image", required=True, metavar="IMG")
    e.add_argument("--landmarks", required=True, metavar="PTS")
    e.add_argument("--drag", required=True, action="append", metavar="X0,Y0:X1,Y1",
                   help="move the face point under pixel (X0,Y0) to (X1,Y1); repeatable")
    e.add_argument("--anchor", action="append", default=[], metavar="X,Y",
                   help="keep the face point under this pixel still; repeatable")
    e.add_argument("--method", default="face-ik",
                   help="deformer plugin (igl-face plugins --kind deformer), or 'all' for one output each")
    e.add_argument("--param", action="append", default=[], metavar="K=V",
                   help="deformer parameter, by its schema (igl-face plugins --kind deformer); repeatable")
    e.add_argument("--out", required=True, metavar="OUT.png",
                   help="the edited photo; with --method all, OUT-<method>.png per deformer")
    e.add_argument("--preview", metavar="PATH", help="also write original, edited and handles side by side")
    e.add_argument("--model", default="sfm", help="morphable model name or .npz file (default: sfm)")
    e.set_defaults(func=run_edit)


def _load_inputs(image: str, landmarks: str) -> tuple[np.ndarray, np.ndarray]:
    from igl_face.fitting.landmarks import load_landmarks
    from igl_face.image import read_image

    return read_image(image), load_landmarks(landmarks)


def side_file(out: str | os.PathLike[str]) -> Path:
    """The JSON file written beside an output: ``OUT.png`` -> ``OUT.json``."""
    return Path(out).with_suffix(".json")


def run_swap_mouth(args: argparse.Namespace) -> int:
    from igl_face.apps.mouth import swap_mouth
    from igl_face.fitting.model_io import load_model
    from igl_face.image import write_image

    inputs = (args.source, args.source_landmarks, args.target, args.target_landmarks)
    outs = [args.out, side_file(args.out)] + ([args.preview] if args.preview else [])
    for o in outs:
        refuse_overwrite(o, *inputs)
    src, src_lm = _load_inputs(args.source, args.source_landmarks)
    tgt, tgt_lm = _load_inputs(args.target, args.target_landmarks)
    model = load_model(args.model)
    res = swap_mouth(src, src_lm, tgt, tgt_lm, model=model, carry_expression=not args.no_expression,
                     blend=args.blend, margin=args.margin)
    info = {"source": os.fspath(args.source), "target": os.fspath(args.target), "output": os.fspath(args.out),
            **res.info}
    write_image(args.out, res.image)
    write_text(side_file(args.out), json.dumps(info, indent=1) + "\n")
    if args.preview:
        write_image(args.preview, _crop_preview(tgt, res.image, res.mask))
    if res.info["pixels"] == 0:
        print(f"igl-face: warning: the target's mouth region is not visible; {args.out} equals the target",
              file=sys.stderr)
    print(f"{args.out}: replaced {res.info['pixels']} pixels (bbox {res.info['bbox']}); "
          f"region described in {side_file(args.out)}")
    return 0


def _crop_preview(before: np.ndarray, after: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Before and after, cropped around the replaced region (with context), side by side."""
    from igl_face.apps.photo import preview

    grown = mask.copy()
    ys, xs = np.nonzero(mask)
    if xs.size:
        pad = max(np.ptp(xs), np.ptp(ys))
        grown[max(0, ys.min() - pad):ys.max() + pad + 1, max(0, xs.min() - pad):xs.max() + pad + 1] = True
    x0, y0, x1, y1 = _box(grown)
    return preview(before[y0:y1, x0:x1], after[y0:y1, x0:x1], labels=("before", "after"))


def parse_drag(text: str) -> tuple[float, float, float, float]:
    """``"X0,Y0:X1,Y1"`` -> ``(x0, y0, x1, y1)``."""
    try:
        a, b = text.split(":")
        x0, y0 = (float(v) for v in a.split(","))
        x1, y1 = (float(v) for v in b.split(","))
    except ValueError:
        raise HandleError(f"--drag {text!r}: expected X0,Y0:X1,Y1 (pixels), e.g. 410,380:420,380") from None
    return x0, y0, x1, y1


def parse_point(text: str) -> tuple[float, float]:
    """``"X,Y"`` -> ``(x, y)``."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise HandleError(f"--anchor {text!r}: expected X,Y (pixels)") from None
    return x, y


def method_outputs(out: str, methods: list[str]) -> dict[str, Path]:
    """Output path per method: ``OUT`` for one, ``OUT-<method>.ext`` for several."""
    p = Path(out)
    if len(methods) == 1:
        return {methods[0]: p}
    return {m: p.with_name(f"{p.stem}-{m}{p.suffix}") for m in methods}


def run_edit(args: argparse.Namespace) -> int:
    from igl_face.apps.edit import edit_photo
    from igl_face.apps.photo import fit_photo, preview
    from igl_face.fitting.model_io import load_model
    from igl_face.image import write_image
    from igl_face.registry import registry

    drags = [parse_drag(d) for d in args.drag]
    anchors = [parse_point(a) for a in args.anchor] or None
    methods = registry.names("deformer") if args.method == "all" else [args.method]
    if args.method == "all" and args.param:
        raise PluginError("--param is for one method; drop it with --method all")
    params = plugin_params("deformer", args.method, args.param) if args.method != "all" else {}
    outs = method_outputs(args.out, methods)
    for o in [*outs.values(), *([args.preview] if args.preview else [])]:
        refuse_overwrite(o, args.image, args.landmarks)
    img, lm = _load_inputs(args.image, args.landmarks)
    model = load_model(args.model)
    fit = fit_photo(img, lm, model)
    results = {}
    for m in methods:
        try:
            res = edit_photo(img, lm, drags, method=m, anchors=anchors, params=params, fit=fit)
        except IglFaceError as exc:
            if args.method != "all":
                raise
            print(f"igl-face: warning: {m}: {exc}", file=sys.stderr)
            continue
        write_image(outs[m], res.image)
        results[m] = res
        errs = ", ".join(f"{e:.2f}" for e in res.errors)
        print(f"{outs[m]}: {m}, drag end reached to {errs} px")
    if not results:
        raise IglFaceError("no deformer could apply these drags")
    if args.preview:
        tiles = [r.image for r in results.values()]
        x0, y0, x1, y1 = _crop_box(img, tiles)
        pics = [img, *tiles, _handles_picture(img, next(iter(results.values())))]
        labels = ("original", *results, f"drags (red), reached by {next(iter(results))} (green)")
        write_image(args.preview, preview(*(t[y0:y1, x0:x1] for t in pics), labels=labels))
    return 0


def _handles_picture(img: np.ndarray, res: Any) -> np.ndarray:
    """The photo with each drag drawn as an arrow (start to end) and where its point went (dot)."""
    import cv2

    from igl_face.apps.photo import colour_layout

    col, _ = colour_layout(img)
    a = col.astype(np.float32) / (257.0 if col.dtype == np.uint16 else 1.0)
    a = np.repeat(a[:, :, None], 3, axis=2) if a.ndim == 2 else a.copy()
    a = np.ascontiguousarray(a.astype(np.uint8))
    t = max(1, round(max(a.shape[:2]) / 400))
    for s, e, got in zip(res.drag_starts, res.drag_ends, res.achieved, strict=True):
        p0 = (round(s[0] - 0.5), round(s[1] - 0.5))
        p1 = (round(e[0] - 0.5), round(e[1] - 0.5))
        cv2.arrowedLine(a, p0, p1, (255, 40, 40), t, cv2.LINE_AA, tipLength=0.3)
        cv2.circle(a, (round(got[0] - 0.5), round(got[1] - 0.5)), 2 * t, (40, 255, 40), -1, cv2.LINE_AA)
    return a


def _crop_box(img: np.ndarray, images: list[np.ndarray]) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the pixels any of ``images`` changed, with context, square-ish."""
    changed = np.zeros(img.shape[:2], bool)
    for im in images:
        d = im != img
        changed |= d.any(axis=2) if d.ndim == 3 else d
    return _box(changed)


def _box(mask: np.ndarray) -> tuple[int, int, int, int]:
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return 0, 0, w, h
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    half = max(xs.max() - xs.min(), ys.max() - ys.min()) * 0.6 + 10
    return (int(max(0, cx - half)), int(max(0, cy - half)), int(min(w, cx + half + 1)),
            int(min(h, cy + half + 1)))
