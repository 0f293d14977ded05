"""``igl-face fit`` and ``igl-face fit-multi``: fit the face model to the landmarks of photos.

::

    igl-face fit --image IMG --landmarks PTS --out DIR [--model sfm] [--contour convex-hull] ...
    igl-face fit-multi --image A --landmarks A.pts --image B --landmarks B.pts --out DIR

``fit`` writes ``DIR/mesh.obj`` (the fitted shape in model space), ``DIR/fit.json`` (camera,
coefficients, per-landmark residuals, iterations, timings) and ``DIR/overlay.png`` (the photo with
the input landmarks in green, their fitted projections in red and the projected mesh).
``fit-multi`` fits one identity to every photo: ``DIR/mesh.obj`` is the identity with a neutral
expression, and each photo ``k`` gets ``mesh_k.obj`` (its expression) and ``overlay_k.png``.
Outputs are written atomically and never replace an input.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from igl_face.errors import IglFaceError
from igl_face.files import refuse_overwrite, write_text

STAGE_KINDS = ("camera", "contour", "expression", "identity", "refine")


def _stage_epilog() -> str:
    """The default stages and their parameters, for ``--help``."""
    from igl_face.cli.params import schema_help
    from igl_face.fitting.driver import DEFAULT_STAGES, EXPRESSION_STAGES
    from igl_face.registry import registry

    lines = ["default stages and their parameters (change one with --param KIND.NAME=VALUE,",
             "e.g. --param refine.max_steps=4; every stage: igl-face plugins):"]
    for kind in STAGE_KINDS:
        names = [DEFAULT_STAGES[kind]] if DEFAULT_STAGES[kind] else sorted(set(EXPRESSION_STAGES.values()))
        for name in names:
            if name not in registry.names(kind):
                continue
            note = " (for a model with this kind of expressions)" if kind == "expression" else ""
            lines.append(f"  --{kind} {name}{note}")
            lines.append(schema_help(kind, name, indent="      "))
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    from igl_face.fitting.driver import DEFAULT_STAGES

    epilog = _stage_epilog()
    for name, multi in (("fit", False), ("fit-multi", True)):
        help_ = ("fit one identity to several photos of one person" if multi
                 else "fit the face model to the landmarks of a photo")
        p = sub.add_parser(name, help=help_, description=__doc__, epilog=epilog,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        action = "append" if multi else "store"
        p.add_argument("--image", required=True, action=action, metavar="IMG", help="photo")
        p.add_argument("--landmarks", required=True, action=action, metavar="PTS",
                       help="its 68 ibug landmarks (.pts, .ljson, .json, .csv)")
        p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
        p.add_argument("--model", default="sfm", help="model name or .npz path (default: sfm)")
        for kind in STAGE_KINDS:
            default = DEFAULT_STAGES[kind]
            what = "the model's kind of expressions" if default is None else default
            extra = ", or 'none'" if kind == "refine" else ""
            p.add_argument(f"--{kind}", default=default, help=f"{kind} stage (default: {what}{extra})")
        p.add_argument("--param", action="append", default=[], metavar="KIND.NAME=VALUE",
                       help="a stage parameter, e.g. refine.max_steps=4 (repeatable; see below)")
        p.add_argument("--max-iterations", type=int, default=10, help="most fitter iterations (default: 10)")
        p.add_argument("--tolerance", type=float, default=1e-2,
                       help="stop when the coefficients change by less than this (relative; default 1e-2)")
        p.add_argument("--noise", type=float, default=None,
                       help="landmark noise as a fraction of the model's eye-corner distance, for every "
                       "stage that has it (default: each stage's own)")
        p.set_defaults(func=run_multi if multi else run_fit)


def _options(args: argparse.Namespace, model: object) -> dict:
    from igl_face.cli.params import grouped_params
    from igl_face.errors import PluginError
    from igl_face.fitting.driver import expression_stage
    from igl_face.registry import registry

    stages: dict[str, object] = {k: getattr(args, k) for k in STAGE_KINDS}
    if stages["refine"] == "none":
        stages["refine"] = None
    if stages["expression"] is None:
        stages["expression"] = expression_stage(model)
    for kind, texts in grouped_params(args.param).items():
        if kind not in STAGE_KINDS:
            raise PluginError(f"--param {kind}.…: {kind!r} is not a stage kind ({', '.join(STAGE_KINDS)})")
        if stages[kind] is None:
            raise PluginError(f"--param {kind}.…: the {kind} stage is off")
        name = str(stages[kind])
        stages[kind] = (name, registry.get(kind, name).parse_params(texts))
    return {**stages, "max_iterations": args.max_iterations, "tolerance": args.tolerance, "noise": args.noise}


def _prepare(args: argparse.Namespace, images: list[str], landmarks: list[str]) -> tuple[Path, list, list]:
    from igl_face.fitting.landmarks import load_landmarks
    from igl_face.image import image_size, read_image

    if len(images) != len(landmarks):
        raise IglFaceError(
            f"{len(images)} --image but {len(landmarks)} --landmarks; give one of each per photo"
        )
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IglFaceError(f"--out {args.out!r} exists and is not a folder")
    imgs = [read_image(p) for p in images]
    lms = [load_landmarks(p) for p in landmarks]
    for p, img, lm in zip(images, imgs, lms, strict=True):
        from igl_face.fitting.landmarks import check_landmarks_in_image

        check_landmarks_in_image(lm, image_size(img), name=os.fspath(p))
    return out, imgs, lms


def _outputs(out: Path, names: list[str], inputs: list[str]) -> list[Path]:
    paths = [out / n for n in names]
    for p in paths:
        refuse_overwrite(p, *inputs)
    out.mkdir(parents=True, exist_ok=True)
    return paths


def _load_model(name: str):  # noqa: ANN202
    from igl_face.fitting.model_io import load_model

    return load_model(name)


def run_fit(args: argparse.Namespace) -> int:
    from igl_face.fitting.api import fit
    from igl_face.image import image_size, write_image
    from igl_face.image.overlay import draw_fit
    from igl_face.mesh import save_mesh

    out, (img,), (lm,) = _prepare(args, [args.image], [args.landmarks])
    mesh_p, json_p, over_p = _outputs(out, ["mesh.obj", "fit.json", "overlay.png"],
                                      [args.image, args.landmarks])
    model = _load_model(args.model)
    r = fit(lm, image_size(img), model=model, **_options(args, model))
    save_mesh(r.mesh, mesh_p)
    d = {"image_path": os.fspath(args.image), "landmarks_path": os.fspath(args.landmarks), **r.to_dict()}
    write_text(json_p, json.dumps(d, indent=1))
    write_image(over_p, draw_fit(img, r))
    print(f"fit {args.image}: {r.iterations} iterations ({'converged' if r.converged else 'not converged'}), "
          f"rms residual {r.rms_residual_px:.2f} px, {1e3 * r.timings['total']:.1f} ms -> {out}")
    return 0


def run_multi(args: argparse.Namespace) -> int:
    from igl_face.fitting.api import fit_multi
    from igl_face.image import image_size, write_image
    from igl_face.image.overlay import draw_fit
    from igl_face.mesh import save_mesh

    out, imgs, lms = _prepare(args, args.image, args.landmarks)
    n = len(imgs)
    names = ["mesh.obj", "fit.json", *(f"mesh_{k}.obj" for k in range(n)),
             *(f"overlay_{k}.png" for k in range(n))]
    paths = _outputs(out, names, [*args.image, *args.landmarks])
    model = _load_model(args.model)
    r = fit_multi(lms, [image_size(i) for i in imgs], model=model, **_options(args, model))
    save_mesh(model.mesh(r.identity), paths[0])
    d = r.to_dict()
    for k, v in enumerate(d["views"]):
        v["image_path"], v["landmarks_path"] = os.fspath(args.image[k]), os.fspath(args.landmarks[k])
    write_text(paths[1], json.dumps(d, indent=1))
    for k, (img, v) in enumerate(zip(imgs, r.views, strict=True)):
        save_mesh(v.mesh, paths[2 + k])
        write_image(paths[2 + n + k], draw_fit(img, v))
    rms = ", ".join(f"{v.rms_residual_px:.2f}" for v in r.views)
    print(f"fit-multi {n} photos: {r.iterations} iterations, rms residuals {rms} px -> {out}")
    return 0
