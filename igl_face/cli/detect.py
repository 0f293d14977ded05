"""``igl-face detect``: the faces and 68 ibug landmarks of a photo, offline, with a detector plugin.

::

    igl-face detect IMG [--out PTS|JSON] [--all-faces] [--face K] [--detector NAME] [--preview PNG]
                        [--param NAME=VALUE ...]

Writes the largest face's landmarks (or the ``--face K``-th largest, 0-based) as an ibug ``.pts``
file, or, for an ``--out`` ending in ``.json``, every requested face with its box, score, 68 points
and their confidences (and the detector's own points). Without ``--out`` the ``.pts`` text goes to
standard output. ``--all-faces`` writes every face: ``OUT_0.pts``, ``OUT_1.pts``, ... (largest
first), or all in one JSON file. An existing output file is never replaced without ``--force`` (a
photo's ``.pts`` beside it is most likely its hand-made annotation). A photo without a face prints
``igl-face: IMG: no face found`` and exits with status 1, writing nothing.

Also here: the ``--detector``, ``--face`` and ``--loss`` options of the commands that detect the
landmarks of a photo given without ``--landmarks`` (``fit``, ``fit-multi``, ``edit``, ``swap-mouth``;
the landmarks and their fit options: ``igl_face.fitting.photo_landmarks``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from igl_face.errors import IglFaceError
from igl_face.files import refuse_overwrite, write_text

DEFAULT_DETECTOR = "mediapipe"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("detect", help="find faces and their 68 ibug landmarks in a photo (offline)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("image", metavar="IMG", help="photo (PNG, JPEG, PPM, ...)")
    p.add_argument("--out", metavar="PTS|JSON", help="output file: .pts (ibug) or .json (default: "
                   ".pts text on standard output)")
    p.add_argument("--all-faces", action="store_true", help="every face, largest first")
    p.add_argument("--face", type=int, default=None, metavar="K",
                   help="the K-th largest face (0-based; default: the largest)")
    add_detector_option(p, face=False)
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a detector parameter, by its schema (igl-face plugins --kind detector); repeatable")
    p.add_argument("--preview", metavar="PNG", help="also draw the detections on the photo")
    p.add_argument("--force", action="store_true",
                   help="replace output files that exist (never the photo); by default an existing "
                   "file, such as the photo's own annotations, is kept and the command stops")
    p.set_defaults(func=run_detect)


def add_detector_option(p: argparse.ArgumentParser, face: bool = True) -> None:
    """``--detector NAME`` (and ``--face K``) for commands that detect landmarks when none are given."""
    p.add_argument("--detector", default=DEFAULT_DETECTOR,
                   help=f"landmark detector plugin (default: {DEFAULT_DETECTOR}; igl-face plugins)")
    if face:
        p.add_argument("--face", type=int, default=None, metavar="K",
                       help="without --landmarks: the K-th largest detected face (0-based; default: largest)")


def add_loss_option(p: argparse.ArgumentParser) -> None:
    """``--loss``: the landmark loss of the fit (default: Huber for detected landmarks)."""
    p.add_argument("--loss", choices=("squared", "huber", "tukey"), default=None,
                   help="landmark loss (default: huber for detected landmarks, weighted by the detector's "
                   "confidences; squared for given ones)")


def _check_output(path: Path, args: argparse.Namespace) -> None:
    refuse_overwrite(path, args.image)
    if path.exists() and not args.force:
        raise IglFaceError(f"{os.fspath(path)} exists (annotations of the photo?); "
                           "give another --out, or --force to replace it")


def _pts_text(lm: np.ndarray) -> str:
    body = "\n".join(f"{x:.6f} {y:.6f}" for x, y in lm)
    return f"version: 1\nn_points: {lm.shape[0]}\n{{\n{body}\n}}\n"


def run_detect(args: argparse.Namespace) -> int:
    from igl_face.image import read_image, write_image
    from igl_face.image.detection import create_detector

    out = Path(args.out) if args.out else None
    if out is not None and out.suffix.lower() not in (".pts", ".json"):
        raise IglFaceError(f"--out {args.out!r}: must end in .pts or .json")
    if args.all_faces and args.face is not None:
        raise IglFaceError("--all-faces and --face exclude each other")
    if args.all_faces and out is None:
        raise IglFaceError("--all-faces needs --out (one .pts per face, or a .json)")
    if args.preview is not None and Path(args.preview).suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise IglFaceError(f"--preview {args.preview!r}: must end in .png or .jpg")
    if out is not None:
        _check_output(out, args)
    if args.preview:
        _check_output(Path(args.preview), args)
    from igl_face.cli.params import plugin_params

    params = plugin_params("detector", args.detector, args.param)
    img = read_image(args.image)
    det = create_detector(args.detector, **params)
    faces = det.detect(img)
    if not faces:
        print(f"igl-face: {args.image}: no face found", file=sys.stderr)
        return 1
    k = 0 if args.face is None else args.face
    if not args.all_faces:
        if k < 0 or k >= len(faces):
            raise IglFaceError(
                f"--face {k}: {len(faces)} face(s) found in {args.image} (0 to {len(faces) - 1})")
        faces = [faces[k]]
    paths: list[Path] = []
    if out is None:
        sys.stdout.write(_pts_text(faces[0].ibug68()))
    elif out.suffix.lower() == ".json":
        doc = {"image": os.fspath(args.image), "detector": det.name, "params": det.get_params(),
               "image_size": [int(img.shape[1]), int(img.shape[0])],
               "faces": [f.to_dict(native=True) for f in faces]}
        write_text(out, json.dumps(doc, indent=1) + "\n")
        paths.append(out)
    else:
        paths = [out] if len(faces) == 1 and not args.all_faces else [
            out.with_name(f"{out.stem}_{i}{out.suffix}") for i in range(len(faces))]
        for p in paths:
            _check_output(p, args)
        for p, f in zip(paths, faces, strict=True):
            write_text(p, _pts_text(f.ibug68()))
    if args.preview:
        from igl_face.image.overlay import draw_detections

        write_image(args.preview, draw_detections(img, faces))
        paths.append(Path(args.preview))
    if paths:
        sizes = ", ".join(f"{f.box[2] - f.box[0]:.0f}x{f.box[3] - f.box[1]:.0f} px (score {f.score:.2f})"
                          for f in faces)
        print(f"{args.image}: {len(faces)} face(s): {sizes} -> {', '.join(os.fspath(p) for p in paths)}")
    return 0
