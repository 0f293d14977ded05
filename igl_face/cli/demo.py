"""``igl-face demo``: run the tour (meshes, then the face model on a sample photo) and print what it wrote.

On a fresh machine the demo downloads what the face steps need (the Surrey Face Model and a
sample photo, from the pinned eos commit, each file checked by SHA-256), asking nothing: it says in
one line what it downloads, how big, and the licence. Without network it says in one line what it
could not fetch, runs the mesh steps and exits 0; ``--offline`` downloads nothing.
"""

from __future__ import annotations

import argparse
import sys

from igl_face.cli.options import number


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run a short tour on the sample meshes and a sample photo, writing its "
                       "results to a folder", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="igl-face-demo", metavar="DIR",
                   help="folder for the results (default ./igl-face-demo)")
    p.add_argument("--steps", metavar="A,B", help="only these steps (comma-separated; see --list)")
    p.add_argument("--list", action="store_true", help="list the steps and exit")
    p.add_argument("--offline", action="store_true",
                   help="download nothing (the face steps run only if the model and photo are installed)")
    p.add_argument("--timeout", type=number(0, 600, lo_open=True), default=30.0, metavar="S",
                   help="network timeout per download, seconds (default 30)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from igl_face import demo

    if args.list:
        for name, fn in demo.STEPS:
            doc = (fn.__doc__ or "").strip().splitlines()
            print(name + (f"  {doc[0]}" if doc else ""))
        return 0
    steps = [s.strip() for s in args.steps.split(",") if s.strip()] if args.steps else None
    try:
        paths = demo.run_demo(args.out, steps=steps, offline=args.offline, quiet=args.quiet,
                              timeout=args.timeout)
    except demo.DemoFailed as exc:
        _listing(args.out, exc.paths)
        print(f"igl-face: error: {exc}", file=sys.stderr)
        return 1
    _listing(args.out, paths)
    return 0


def _listing(out: str, paths: list) -> None:
    from igl_face.files import display_path

    print(f"wrote {len(paths)} files under {display_path(out)}:")
    for p in paths:
        print(f"  {display_path(p)}")
