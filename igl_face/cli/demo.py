"""``igl-face demo``: run the tour on the sample meshes and print what it wrote."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run a short tour on the sample meshes, writing its results to a folder")
    p.add_argument("--out", default="igl-face-demo", metavar="DIR",
                   help="folder for the results (default ./igl-face-demo)")
    p.add_argument("--steps", metavar="A,B", help="only these steps (comma-separated; see --list)")
    p.add_argument("--list", action="store_true", help="list the steps and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from igl_face import demo

    if args.list:
        for name, fn in demo.STEPS:
            doc = (fn.__doc__ or "").strip().splitlines()
            print(name + (f"  {doc[0]}" if doc else ""))
        return 0
    steps = [s.strip() for s in args.steps.split(",") if s.strip()] if args.steps else None
    paths = demo.run_demo(args.out, steps=steps)
    print(f"wrote {len(paths)} files under {args.out}:")
    for p in paths:
        print(f"  {p}")
    return 0
