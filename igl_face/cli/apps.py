"""``igl-face swap-mouth`` and ``igl-face edit``: the two photo applications."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from igl_face.cli.detect import DEFAULT_DETECTOR, add_detector_option, add_loss_option
from igl_face.cli.options import number
from igl_face.cli.params import plugin_params
from igl_face.errors import HandleError, IglFaceError, PluginError
from igl_face.files import IMAGE_EXTENSIONS, StagedOutputs, check_outputs, display_path, write_text

if TYPE_CHECKING:
    from igl_face.fitting.photo_landmarks import PhotoLandmarks


def _edit_epilog() -> str:
    from igl_face.apps.edit import EDIT_DEFAULTS

    lines = ["photo editing runs these deformer parameters unless --param sets them:"]
    lines += [f"  {m}: " + " ".join(f"{k}={v}" for k, v in p.items()) for m, p in EDIT_DEFAULTS.items()]
    lines.append("every other parameter is the plugin's default (igl-face plugins --kind deformer)")
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "swap-mouth", help="put the mouth of one face photo into another",
        description="Fit the model to both photos and replace the target's mouth region by the "
                    "source's mouth (same surface points), Poisson-blended. Writes OUT and OUT.json "
                    "(which region was replaced, the colour match, the resampling). The mouth is "
                    "matched in colour and tone (Lab) to the target and blended so nothing clips.",
    )
    p.add_argument("--source", required=True, metavar="IMG", help="photo the mouth comes from")
    p.add_argument("--source-landmarks", metavar="PTS", help="its 68 ibug landmarks (default: detected)")
    p.add_argument("--target", required=True, metavar="IMG", help="photo whose mouth is replaced")
    p.add_argument("--target-landmarks", metavar="PTS", help="its 68 ibug landmarks (default: detected)")
    p.add_argument("--out", required=True, metavar="OUT.png", help="the result (target's size and mode)")
    p.add_argument("--preview", metavar="PATH", help="also write a before/after picture")
    p.add_argument("--no-expression", action="store_true",
                   help="keep the target's mouth expression (by default the source's is carried over)")
    p.add_argument("--blend", default="poisson", choices=["poisson", "mixed", "none"],
                   help="seam blending (default: poisson)")
    p.add_argument("--margin", type=number(0, 5), default=0.2,
                   help="region margin around the mouth, fraction of the mouth width, in [0, 5] "
                        "(default 0.2)")
    p.add_argument("--model", default="sfm", help="morphable model name or .npz file (default: sfm)")
    add_detector_option(p, face=False)
    p.add_argument("--source-face", type=int, default=None, metavar="K",
                   help="without --source-landmarks: the K-th largest face of the source (default: largest)")
    p.add_argument("--target-face", type=int, default=None, metavar="K",
                   help="without --target-landmarks: the K-th largest face of the target (default: largest)")
    add_loss_option(p)
    p.set_defaults(func=run_swap_mouth)

    e = sub.add_parser(
        "edit", help="edit a face photo by dragging points of the face",
        description="Fit the model, turn each drag into a surface-point handle, deform the fitted "
                    "mesh with a deformer plugin and warp the photo by the mesh's motion.",
        epilog=_edit_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("--image", required=True, metavar="IMG")
    e.add_argument("--landmarks", metavar="PTS", help="its 68 ibug landmarks (default: detected)")
    e.add_argument("--drag", required=True, action="append", metavar="X0,Y0:X1,Y1",
                   help="move the face point under pixel (X0,Y0) to (X1,Y1); repeatable")
    e.add_argument("--anchor", action="append", default=[], metavar="X,Y",
                   help="keep the face point under this pixel still; repeatable")
    e.add_argument("--method", default="face-ik",
                   help="deformer plugin (igl-face plugins --kind deformer), or 'all' for one output each")
    e.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="deformer parameter, by its schema (igl-face plugins --kind deformer); repeatable")
    e.add_argument("--out", required=True, metavar="OUT.png",
                   help="the edited photo; with --method all, OUT-<method>.png per deformer")
    e.add_argument("--preview", metavar="PATH", help="also write original, edited and handles side by side")
    e.add_argument("--model", default="sfm", help="morphable model name or .npz file (default: sfm)")
    add_detector_option(e)
    add_loss_option(e)
    e.set_defaults(func=run_edit)


def _load_inputs(image: str, landmarks: str | None, detector: str = DEFAULT_DETECTOR,
                 face: int | None = None) -> tuple[np.ndarray, PhotoLandmarks]:
    """The photo and its ``PhotoLandmarks``: read from ``landmarks``, or detected when it is None."""
    from igl_face.fitting.photo_landmarks import photo_landmarks
    from igl_face.image import read_image

    img = read_image(image)
    return img, photo_landmarks(img, image, landmarks, detector, face)


def _fit(img: np.ndarray, pl: PhotoLandmarks, model: Any, loss: str | None, what: str) -> Any:
    """The fit of a photo's landmarks with their options (detected: confidence-weighted, robust)."""
    from igl_face.apps.photo import fit_photo

    return fit_photo(img, pl.landmarks, model, what, **pl.fit_options(loss))


def _landmarks_note(pl: PhotoLandmarks, path: str | None) -> str:
    return f"detected ({pl.detector})" if pl.detected else display_path(path)


def side_file(out: str | os.PathLike[str]) -> Path:
    """The JSON file written beside an output: ``OUT.png`` -> ``OUT.json``."""
    return Path(out).with_suffix(".json")


def run_swap_mouth(args: argparse.Namespace) -> int:
    from igl_face.apps.mouth import swap_mouth
    from igl_face.fitting.model_io import load_model
    from igl_face.image import write_image

    inputs = [p for p in (args.source, args.source_landmarks, args.target, args.target_landmarks) if p]
    outs = [args.out, side_file(args.out)] + ([args.preview] if args.preview else [])
    check_outputs(outs, inputs, extensions={args.out: IMAGE_EXTENSIONS, args.preview: IMAGE_EXTENSIONS})
    src, src_pl = _load_inputs(args.source, args.source_landmarks, args.detector, args.source_face)
    tgt, tgt_pl = _load_inputs(args.target, args.target_landmarks, args.detector, args.target_face)
    model = load_model(args.model)
    res = swap_mouth(src, src_pl.landmarks, tgt, tgt_pl.landmarks, carry_expression=not args.no_expression,
                     blend=args.blend, margin=args.margin,
                     source_fit=_fit(src, src_pl, model, args.loss, "source landmarks"),
                     target_fit=_fit(tgt, tgt_pl, model, args.loss, "target landmarks"))
    info = {"source": display_path(args.source), "target": display_path(args.target),
            "source_landmarks": _landmarks_note(src_pl, args.source_landmarks),
            "target_landmarks": _landmarks_note(tgt_pl, args.target_landmarks),
            "output": display_path(args.out), **res.info}
    with StagedOutputs() as stage:  # the photo, its description and the preview: all or none
        write_image(stage.path_for(args.out), res.image)
        write_text(stage.path_for(side_file(args.out)), json.dumps(info, indent=1) + "\n")
        if args.preview:
            write_image(stage.path_for(args.preview), _crop_preview(tgt, res.image, res.mask, args.blend))
    rs = res.info["resampling"]
    if rs["factor"] > 1.25:
        print(f"igl-face: note: the source's mouth has fewer pixels than the target's: it is upsampled "
              f"{rs['factor']:.1f}x (bilinear, no ringing) and looks softer than the target photo",
              file=sys.stderr)
    if res.info["pixels"] == 0:
        print(f"igl-face: warning: the target's mouth region is not visible; {display_path(args.out)} "
              "equals the target", file=sys.stderr)
    print(f"{display_path(args.out)}: replaced {res.info['pixels']} pixels (bbox {res.info['bbox']}); "
          f"region described in {side_file(args.out)}")
    return 0


def _crop_preview(before: np.ndarray, after: np.ndarray, mask: np.ndarray, blend: str) -> np.ndarray:
    """Before, after and the replaced region's outline, the same crop around the region."""
    from igl_face.apps.photo import crop_box, preview

    box = crop_box(mask, context=0.6)
    return preview(before, after, after, box=box, outlines={2: mask},
                   labels=("target, before", f"after ({blend} blend)", "replaced region"))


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
    all_outs = [*outs.values(), *([args.preview] if args.preview else [])]
    check_outputs(all_outs, [p for p in (args.image, args.landmarks) if p],
                  extensions={os.fspath(o): IMAGE_EXTENSIONS for o in all_outs})
    img, pl = _load_inputs(args.image, args.landmarks, args.detector, args.face)
    lm = pl.landmarks
    from igl_face.apps.edit import check_drags_in_photo

    check_drags_in_photo(drags, img)
    model = load_model(args.model)
    fit = _fit(img, pl, model, args.loss, "landmarks")
    results = {}
    with StagedOutputs() as stage:  # every edited photo and the preview, or none
        for m in methods:
            try:
                res = edit_photo(img, lm, drags, method=m, anchors=anchors, params=params, fit=fit)
            except IglFaceError as exc:
                if args.method != "all":
                    raise
                print(f"igl-face: warning: {m}: {exc}", file=sys.stderr)
                continue
            write_image(stage.path_for(outs[m]), res.image)
            results[m] = res
        if not results:
            raise IglFaceError("no deformer could apply these drags")
        if args.preview:
            write_image(stage.path_for(args.preview), _edit_preview(img, results))
    for m, res in results.items():
        errs = ", ".join(f"{e:.2f}" for e in res.errors)
        shown = " ".join(f"{k}={v}" for k, v in res.params.items())
        print(f"{display_path(outs[m])}: {m} ({shown}), drag end reached to {errs} px")
    return 0


def _edit_preview(img: np.ndarray, results: dict[str, Any]) -> np.ndarray:
    """The photo with the drags as arrows, then each deformer's result with where the dragged
    points went, all the same crop (the face: its landmarks and the drags, with context)."""
    from igl_face.apps.photo import preview
    from igl_face.image.overlay import face_box

    first = next(iter(results.values()))
    h, w = img.shape[:2]
    pts = np.vstack([np.asarray(first.fit.landmarks, np.float64), first.drag_starts, first.drag_ends])
    box = face_box(pts, (w, h), margin=0.15)
    pics = [img, *(r.image for r in results.values())]
    labels = ("original, drags: start -> end", *(f"deformer: {m}" for m in results))
    dots = {i + 1: r.achieved for i, r in enumerate(results.values())}
    return preview(*pics, labels=labels, box=box, arrows={0: (first.drag_starts, first.drag_ends)},
                   dots=dots)
