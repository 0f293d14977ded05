"""The ``igl-face`` command: parses arguments, calls the Python API, reports errors in one line.

Each group of sub-commands lives in its own module with a ``register(subparsers)`` function.
An ``IglFaceError`` (bad file, bad argument, missing data) prints ``igl-face: error: ...`` and
exits with status 2; no traceback reaches the user for a mistake of theirs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from igl_face.errors import IglFaceError

COMMAND_MODULES = (
    "igl_face.cli.demo",
    "igl_face.cli.plugins",
    "igl_face.cli.mesh",
    "igl_face.cli.deform",
    "igl_face.cli.fit",
    "igl_face.cli.detect",
    "igl_face.cli.model",
    "igl_face.cli.apps",
    "igl_face.cli.batch",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="igl-face",
        description="Fit 3D morphable face models to landmarks and deform face meshes.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``igl-face`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except IglFaceError as exc:
        print(f"igl-face: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("igl-face: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (``igl-face plugins | head``): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
