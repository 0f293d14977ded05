"""``igl-face fit`` and ``igl-face fit-multi``: fit the face model to the landmarks of photos.

::

    igl-face fit --image IMG [--landmarks PTS] --out DIR [--model sfm] [--contour convex-hull] ...
    igl-face fit-multi --image A [--landmarks A.pts] --image B [--landmarks B.pts] --out DIR

Without ``--landmarks`` the landmarks are detected in the photo (``--detector``, default
``mediapipe``; the largest face, or ``--face K``), each weighted by the detector's confidence and
fitted with the Huber loss (``--loss``), and the overlay marks them as detected (sky-blue diamonds).

``fit`` writes ``DIR/mesh.obj`` (the fitted shape in model space), ``DIR/fit.json`` (camera,
coefficients, per-landmark residuals, iterations, timings) and ``DIR/overlay.png`` (the photo
cropped to the face, ``--full`` for all of it: the projected mesh, the given landmarks as blue discs,
their fitted points as orange crosses, a legend and the rms residual).
``fit-multi`` fits one identity to every photo: ``DIR/mesh.obj`` is the identity with a neutral
expression, and each photo ``k`` gets ``mesh_k.obj`` (its expression) and ``overlay_k.png``.
With ``--texture`` the photo's colours are extracted into the model's UV layout: ``mesh.obj``
gains texture coordinates and a material, ``mesh.mtl`` and ``texture.png`` (RGBA; alpha 0 where
the photo does not see the face) sit beside it, and ``mesh.glb`` holds the same textured mesh for
any glTF viewer. ``fit-multi --texture`` blends the photos' textures texel by texel, each weighted
by how frontally its photo sees the texel, and also writes each photo's own ``texture_k.png``.
Outputs are written atomically and never replace an input.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from igl_face.checks import MAX_ITERATIONS
from igl_face.cli.options import count, number
from igl_face.errors import IglFaceError
from igl_face.files import (
    StagedOutputs,
    check_output_folder,
    check_outputs,
    check_writable_folder,
    display_path,
    write_text,
)
from igl_face.fitting.stage_compare import MAX_REPEATS

if TYPE_CHECKING:
    from igl_face.fitting.photo_landmarks import PhotoLandmarks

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
        p.add_argument("--landmarks", action=action, metavar="PTS",
                       help="its 68 ibug landmarks (.pts, .ljson, .json, .csv); without it they are detected"
                       + (" (give it for every photo or for none)" if multi else ""))
        from igl_face.cli.detect import add_detector_option, add_loss_option

        add_detector_option(p)
        add_loss_option(p)
        p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
        p.add_argument("--model", default="sfm", help="model name or .npz path (default: sfm)")
        for kind in STAGE_KINDS:
            default = DEFAULT_STAGES[kind]
            what = "the model's kind of expressions" if default is None else default
            extra = ", or 'none'" if kind == "refine" else ""
            p.add_argument(f"--{kind}", default=default, help=f"{kind} stage (default: {what}{extra})")
        p.add_argument("--param", action="append", default=[], metavar="KIND.NAME=VALUE",
                       help="a stage parameter, e.g. refine.max_steps=4 (repeatable; see below)")
        p.add_argument("--max-iterations", type=count(1, MAX_ITERATIONS), default=10,
                       help=f"most fitter iterations, 1 to {MAX_ITERATIONS} (default: 10)")
        p.add_argument("--tolerance", type=number(0, 1, lo_open=True), default=1e-2,
                       help="stop when the coefficients change by less than this (relative, in (0, 1]; "
                       "default 1e-2)")
        p.add_argument("--full", action="store_true",
                       help="draw the overlay over the whole photo (default: cropped to the face)")
        p.add_argument("--noise", type=number(0, 10, lo_open=True), default=None,
                       help="landmark noise as a fraction of the model's eye-corner distance, in (0, 10], "
                       "for every stage that has it (default: each stage's own)")
        p.add_argument("--focal-mm", type=number(0, 10_000, lo_open=True), default=None, metavar="MM",
                       help="lens focal length for --camera perspective (with --sensor-mm; default: the "
                       "photo's EXIF FocalLengthIn35mmFilm, else estimated under a prior)")
        p.add_argument("--sensor-mm", type=number(0, 1000, lo_open=True), default=36.0, metavar="MM",
                       help="sensor width for --focal-mm (default: 36, a full-frame or 35 mm equivalent)")
        p.add_argument("--texture", action="store_true",
                       help="also extract the photo's texture (mesh.obj with uv, mesh.mtl, texture.png, "
                       "mesh.glb)")
        p.add_argument("--texture-size", type=int, default=1024, metavar="N",
                       help="texture width and height in texels (default: 1024)")
        p.add_argument("--max-angle", type=number(), default=75.0, metavar="DEG",
                       help="leave out surface seen more obliquely than this (default: 75 degrees)")
        p.set_defaults(func=run_multi if multi else run_fit)
    register_fit_compare(sub)


def register_fit_compare(sub: argparse._SubParsersAction) -> None:
    from igl_face.fitting import stage_compare

    p = sub.add_parser("fit-compare", help="fit every combination of fitter stages on the same photo(s)",
                       description=stage_compare.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--image", action="append", default=[], metavar="IMG", help="a photo (repeatable)")
    p.add_argument("--landmarks", action="append", default=[], metavar="PTS",
                   help="its 68 landmarks (repeatable, one per --image; without any: detected)")
    p.add_argument("--folder", metavar="DIR", help="every photo in DIR with NAME.pts beside it")
    p.add_argument("--vary", action="append", default=[], required=True, metavar="KIND=A,B",
                   help="a stage kind and the plugins to try (repeatable): contour=model-contour,convex-hull")
    p.add_argument("--model", default="sfm", help="model name or .npz (default: sfm)")
    from igl_face.cli.detect import add_detector_option

    add_detector_option(p, face=False)
    p.set_defaults(face=None)
    p.add_argument("--repeats", type=count(1, MAX_REPEATS), default=3,
                   help="timed fits per combination and photo (median; 1 to 1000)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for fit-compare.md/.json, overlays.png")
    p.set_defaults(func=run_fit_compare)


PHOTO_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp")


def run_fit_compare(args: argparse.Namespace) -> int:
    from igl_face.fitting.stage_compare import Photo, combinations, compare_stages, write_stage_report

    vary: dict[str, list[str]] = {}
    for item in args.vary:
        kind, eq, names = item.partition("=")
        if not eq or not kind.strip():
            raise IglFaceError(f"--vary {item!r}: expected KIND=PLUGIN[,PLUGIN...]")
        if kind.strip() in vary:
            raise IglFaceError(f"--vary {kind.strip()}: given twice; list its plugins in one --vary")
        vary[kind.strip()] = [n.strip() for n in names.split(",") if n.strip()]
    combinations(vary)  # every stage checked before any work
    if args.repeats < 1:
        raise IglFaceError("--repeats must be at least 1")
    images, lms = list(args.image), list(args.landmarks)
    if args.folder:
        if not os.path.isdir(args.folder):
            raise IglFaceError(f"--folder {args.folder!r} is not a folder")
        for name in sorted(os.listdir(args.folder)):
            stem, ext = os.path.splitext(name)
            pts = os.path.join(args.folder, stem + ".pts")
            if ext.lower() in PHOTO_EXTENSIONS and os.path.isfile(pts):
                images.append(os.path.join(args.folder, name))
                lms.append(pts)
        if not images:
            raise IglFaceError(f"--folder {args.folder!r}: no photo with a NAME.pts beside it")
    if not images:
        raise IglFaceError("fit-compare: give --image IMG --landmarks PTS (repeatable) or --folder DIR")
    if lms and len(lms) != len(images):
        raise IglFaceError(f"{len(images)} photos but {len(lms)} --landmarks: give one per --image, or none "
                           "to detect them")
    out, imgs, marks = _prepare(args, images, lms or None)
    _outputs(out, ["fit-compare.md", "fit-compare.json", "overlays.png"], [*images, *lms])
    model = _load_model(args.model)
    photos = [Photo(os.path.splitext(os.path.basename(p))[0], i, m.landmarks, m.fit_options(), m.detected)
              for p, i, m in zip(images, imgs, marks, strict=True)]
    res = compare_stages(photos, vary, model=model, repeats=args.repeats)
    with StagedOutputs(out) as stage:  # the three report files, or none
        write_stage_report(stage.dir(), photos, res)
    stat = "mean"
    for c in res["combinations"]:
        s = res["summary"][c]
        print(f"{c}: landmark error {s['landmark_error_px'][stat]:.3g} px (median "
              f"{s['landmark_error_px']['median']:.3g}), outline {s['outline_distance_px'][stat]:.3g} px, "
              f"{s['iterations'][stat]:.3g} iterations, {1e3 * s['seconds'][stat]:.3g} ms")
    print(f"wrote {out / 'fit-compare.md'}, fit-compare.json, overlays.png ({len(photos)} photos x "
          f"{len(res['combinations'])} combinations)")
    return 0


def _camera_params(args: argparse.Namespace, images: list[str]) -> dict:
    """The focal length a perspective camera stage gets from --focal-mm or the photos' EXIF."""
    from igl_face.registry import registry

    name = args.camera
    if name not in registry.names("camera") or "perspective" not in registry.get("camera", name).capabilities:
        if args.focal_mm is not None:
            raise IglFaceError(f"--focal-mm is for a perspective camera (--camera perspective), not {name!r}")
        return {}
    if args.focal_mm is not None:
        if not (args.focal_mm > 0 and args.sensor_mm > 0):
            raise IglFaceError(f"--focal-mm {args.focal_mm} and --sensor-mm {args.sensor_mm} must be "
                               "positive")
        return {"focal_mm": args.focal_mm, "sensor_mm": args.sensor_mm}
    from igl_face.image.exif import focal_length_35mm

    found = {focal_length_35mm(p) for p in images}
    if len(found) == 1 and None not in found:
        return {"focal_35mm": found.pop()}
    return {}


def _options(args: argparse.Namespace, model: object, images: list[str] | None = None) -> dict:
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
    extra = _camera_params(args, images or [])
    if extra:
        name, given = (stages["camera"], {}) if isinstance(stages["camera"], str) else stages["camera"]
        stages["camera"] = (name, {**extra, **given})  # an explicit --param camera.... wins
    return {**stages, "max_iterations": args.max_iterations, "tolerance": args.tolerance, "noise": args.noise}


def _prepare(args: argparse.Namespace, images: list[str],
             landmarks: list[str] | None) -> tuple[Path, list, list[PhotoLandmarks]]:
    """``(out, images, PhotoLandmarks per image)``; landmarks detected when none are given."""
    from igl_face.fitting.photo_landmarks import photo_landmarks
    from igl_face.image import read_image

    if landmarks is not None and len(images) != len(landmarks):
        raise IglFaceError(
            f"{len(images)} --image but {len(landmarks)} --landmarks; give one of each per photo, "
            "or none to detect them"
        )
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise IglFaceError(f"--out {display_path(args.out)}: exists and is not a folder")
    check_writable_folder(out, f"--out {display_path(args.out)}")
    imgs = [read_image(p) for p in images]
    given = landmarks if landmarks is not None else [None] * len(images)
    got = [photo_landmarks(img, p, lp, args.detector, args.face)
           for p, img, lp in zip(images, imgs, given, strict=True)]
    return out, imgs, got


def _source(pl: PhotoLandmarks, landmarks_path: str | None) -> dict:
    """fit.json's record of where a photo's landmarks came from."""
    if not pl.detected:
        return {"landmarks_path": _text_path(landmarks_path)}
    return {"landmarks_path": None, "landmarks_detector": pl.detector,
            "landmark_weights": pl.weights.tolist()}


def _outputs(out: Path, names: list[str], inputs: list[str]) -> list[Path]:
    paths = [out / n for n in names]
    check_output_folder(out, inputs, f"--out {display_path(out)}")
    check_outputs(paths, inputs, create_folders=True)  # the folder itself is created at the end
    return paths


def _text_path(p: str) -> str:
    """A path for a JSON document (a name that is not UTF-8 shows its bytes escaped)."""
    return display_path(p)


def _load_model(name: str):  # noqa: ANN202
    from igl_face.fitting.model_io import load_model

    return load_model(name)


def run_fit(args: argparse.Namespace) -> int:
    from igl_face.fitting.api import fit
    from igl_face.image import image_size, write_image
    from igl_face.image.overlay import draw_fit
    from igl_face.mesh import save_mesh

    given = None if args.landmarks is None else [args.landmarks]
    out, (img,), (pl,) = _prepare(args, [args.image], given)
    model = _load_model(args.model)
    _check_texture_args(args, model)
    opts = _options(args, model, [args.image])
    names = ["mesh.obj", "fit.json", "overlay.png", *(TEXTURE_FILES if args.texture else ())]
    mesh_p, json_p, over_p, *_ = _outputs(out, names, [args.image, *(given or [])])
    r = fit(pl.landmarks, image_size(img), model=model, **pl.fit_options(args.loss), **opts)
    d = {"image_path": _text_path(args.image), **_source(pl, args.landmarks), **r.to_dict()}
    extra = ""
    with StagedOutputs(out) as stage:  # every file or none, moved into out at the end
        sd = stage.dir()
        if args.texture:
            from igl_face.fitting.texture import extract_texture, texture_coverage

            tex = extract_texture(r, img, size=args.texture_size, max_angle=args.max_angle)
            cov = texture_coverage(tex, model)
            _write_textured(sd / mesh_p.name, r.vertices, model, tex)
            d["texture"] = {"file": "texture.png", "size": args.texture_size, "max_angle": args.max_angle,
                            "coverage": cov}
            extra = f", texture coverage {100 * cov:.1f}%"
        else:
            save_mesh(r.mesh, sd / mesh_p.name)
        write_text(sd / json_p.name, json.dumps(d, indent=1))
        write_image(sd / over_p.name, draw_fit(img, r, full=args.full, detected=pl.detected))
    state = "converged" if r.converged else "not converged"
    print(f"fit {display_path(args.image)}: {r.iterations} iterations ({state}), "
          f"rms residual {r.rms_residual_px:.2f} px, {1e3 * r.timings['total']:.1f} ms{extra} "
          f"-> {display_path(out)}")
    return 0


TEXTURE_FILES = ("mesh.mtl", "texture.png", "mesh.glb")


def _check_texture_args(args: argparse.Namespace, model: object) -> None:
    """Refuse texture options that cannot work before anything is fitted or written."""
    if not args.texture:
        return
    if getattr(model, "texcoords", None) is None:
        raise IglFaceError(f"--texture: the model '{model.name}' has no texture coordinates (UV layout)")
    if not 16 <= args.texture_size <= 16384:
        raise IglFaceError(f"--texture-size must be in [16, 16384], got {args.texture_size}")
    if not 0 < args.max_angle <= 90:
        raise IglFaceError(f"--max-angle must be in (0, 90] degrees, got {args.max_angle}")


def _write_textured(mesh_p: Path, V: object, model: object, tex: object) -> None:
    from igl_face.mesh.textured_io import write_glb, write_textured_obj

    write_textured_obj(mesh_p, V, model.faces, model.texcoords, tex)
    write_glb(mesh_p.with_suffix(".glb"), V, model.faces, model.texcoords, tex, units=model.units)


def run_multi(args: argparse.Namespace) -> int:
    from igl_face.fitting.api import fit_multi
    from igl_face.image import image_size

    out, imgs, pls = _prepare(args, args.image, args.landmarks)
    n = len(imgs)
    model = _load_model(args.model)
    _check_texture_args(args, model)
    opts = _options(args, model, args.image)
    names = ["mesh.obj", "fit.json", *(f"mesh_{k}.obj" for k in range(n)),
             *(f"overlay_{k}.png" for k in range(n))]
    if args.texture:
        names += [*TEXTURE_FILES, *(f"texture_{k}.png" for k in range(n))]
    paths = _outputs(out, names, [*args.image, *(args.landmarks or [])])
    from igl_face.fitting.photo_landmarks import joint_fit_options

    r = fit_multi([p.landmarks for p in pls], [image_size(i) for i in imgs], model=model,
                  **joint_fit_options(pls, args.loss), **opts)
    from igl_face.progress import progress

    d = r.to_dict()
    for k, v in enumerate(d["views"]):
        v["image_path"] = _text_path(args.image[k])
        v.update(_source(pls[k], None if args.landmarks is None else args.landmarks[k]))
    detected = [p.detected for p in pls]
    extra = ""
    stage = StagedOutputs(out, owns=("mesh_*.obj", "overlay_*.png", "texture_*.png"))
    with stage:  # every file or none; an earlier run's files of more photos are removed
        sd = stage.dir()
        paths = [sd / p.name for p in paths]
        extra = _write_multi(args, r, d, imgs, model, paths, sd, detected, progress)
    rms = ", ".join(f"{v.rms_residual_px:.2f}" for v in r.views)
    print(f"fit-multi {n} photos: {r.iterations} iterations, rms residuals {rms} px{extra} "
          f"-> {display_path(out)}")
    return 0


def _write_multi(args: argparse.Namespace, r: object, d: dict, imgs: list, model: object, paths: list[Path],
                 out: Path, detected: list[bool], progress: object) -> str:
    """Write fit-multi's files into the staging folder ``out``; the texture note for the summary."""
    from igl_face.image import write_image
    from igl_face.image.overlay import draw_fit
    from igl_face.mesh import save_mesh

    n = len(imgs)
    extra = ""
    if args.texture:
        from igl_face.fitting.texture import extract_texture, merge_textures, texture_coverage

        pairs = [extract_texture(v, img, size=args.texture_size, max_angle=args.max_angle, return_weight=True)
                 for v, img in zip(r.views, imgs, strict=True)]
        texs, wts = [t for t, _ in pairs], [wt for _, wt in pairs]
        merged = merge_textures(texs, wts)
        covs = [texture_coverage(t, model) for t in texs]
        cov = texture_coverage(merged, model)
        _write_textured(paths[0], model.shape(r.identity), model, merged)
        for k, t in enumerate(texs):
            write_image(out / f"texture_{k}.png", t)
        d["texture"] = {"file": "texture.png", "size": args.texture_size, "max_angle": args.max_angle,
                        "coverage": cov, "coverage_per_photo": covs}
        extra = (f", texture coverage {100 * cov:.1f}% (per photo "
                 + ", ".join(f"{100 * c:.1f}%" for c in covs) + ")")
    else:
        save_mesh(model.mesh(r.identity), paths[0])
    write_text(paths[1], json.dumps(d, indent=1))
    views = zip(imgs, r.views, strict=True)
    for k, (img, v) in enumerate(progress(views, total=n, desc="writing views", quiet=args.quiet)):
        save_mesh(v.mesh, paths[2 + k])
        write_image(paths[2 + n + k], draw_fit(img, v, full=args.full, detected=detected[k]))
    return extra
