"""The ``igl-face`` command: parses arguments, calls the Python API, reports errors in one line.

Each group of sub-commands lives in its own module with a ``register(subparsers)`` function.
An ``IglFaceError`` (bad file, bad argument, missing data) prints ``igl-face: error: ...`` and
exits with status 2; no traceback reaches the user for a mistake of theirs.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from igl_face.errors import IglFaceError


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line, ``igl-face: error: ...``, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        from igl_face.files import display_path

        cmd = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f"{cmd}: " if cmd else ""
        hint = f" (see igl-face {cmd + ' ' if cmd else ''}--help)"
        print(f"igl-face: error: {where}{display_path(message)}{hint}", file=sys.stderr)
        raise SystemExit(2)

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
    parser = OneLineParser(
        prog="igl-face",
        description="Fit 3D morphable face models to landmarks and deform face meshes.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=OneLineParser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(sub)
    for p in sub.choices.values():
        if not any("--quiet" in a.option_strings for a in p._actions):
            p.add_argument("--quiet", action="store_true",
                           help="no progress bars or notices (off anyway when stdout is not a terminal)")
    return parser


COMPILED = {"deform", "compare", "edit", "swap-mouth", "fit", "fit-multi", "fit-batch", "demo"}
"""Commands that run the compiled kernels (their first run in a fresh cache compiles them)."""


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    from igl_face.files import display_path

    print(f"igl-face: warning: {display_path(str(message))}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``igl-face`` console script."""
    from igl_face.files import Terminated, install_signal_handlers

    install_signal_handlers()
    warnings.showwarning = _show_warning  # one line each, as errors are
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C while the commands' modules are imported
        print("igl-face: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("igl-face: terminated", file=sys.stderr)
        return 143
    except Exception as exc:
        # Ctrl-C inside an import can surface as another error (a RuntimeError from __set_name__)
        # whose cause is the KeyboardInterrupt: still an interruption, not a crash
        if _interrupted(exc):
            print("igl-face: interrupted", file=sys.stderr)
            return 130
        raise


def _interrupted(exc: BaseException) -> bool:
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _main(argv: Sequence[str] | None) -> int:
    from igl_face.files import Terminated, display_path

    with contextlib.suppress(AttributeError, ValueError):  # a name that is not UTF-8 never crashes print
        sys.stdout.reconfigure(errors="backslashreplace")  # type: ignore[union-attr]
    parser = build_parser()
    args = parser.parse_args(argv)  # a usage error: one line, SystemExit(2)
    try:
        from igl_face.progress import set_quiet

        set_quiet(True if args.quiet else None)
        if args.command in COMPILED:
            from igl_face.progress import announce_compilation

            announce_compilation(args.command)
        status = int(args.func(args) or 0)
        if args.command in COMPILED and status == 0:
            from igl_face.progress import mark_kernels_cached

            mark_kernels_cached(args.command)
        return status
    except IglFaceError as exc:
        msg = " ".join(display_path(str(exc)).split("\n"))
        print(f"igl-face: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("igl-face: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("igl-face: terminated", file=sys.stderr)
        return 143
    except BrokenPipeError:
        # The reader of our output went away (``igl-face plugins | head``): not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
