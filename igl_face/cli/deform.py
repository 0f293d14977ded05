"""``igl-face deform`` and ``igl-face compare``: deform a mesh with one method, or compare them all.

::

    igl-face deform MESH --method NAME --handles H --out OUT.obj [--param key=value ...]
    igl-face compare MESH --handles H --out DIR [--methods a,b] [--param method.key=value ...]

``MESH`` is a mesh file (OBJ, OFF, PLY, STL), or ``model:sfm`` / ``model:PATH.npz`` for the mean
face of a morphable model as a model instance (so that ``face-ik`` applies; give its handles as
JSON; without ``--handles`` the model-face case of ``igl_face.deform.compare.model_face_setup`` is used:
ten landmark handles and a smile), or ``libigl:knight`` / ``libigl:bust`` for the libigl
tutorial set-ups from the shared data (their selection files and tutorial motions; no
``--handles`` needed).
``H`` is a handle file (``.json``, or a libigl selection ``.dmat`` whose targets are the rest
positions); ``--move GROUP=dx,dy,dz`` translates one handle group's targets (``--move=-1=dx,dy,dz``: every
group not moved otherwise). Parameter values are Python literals (``10``, ``1e-3``, ``True``,
``'spokes'``), or else strings. Outputs are written atomically and never replace an input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from igl_face.cli.params import grouped_params, plugin_params
from igl_face.deform.handles import Handles
from igl_face.errors import HandleError, IglFaceError
from igl_face.files import refuse_overwrite, write_text
from igl_face.mesh import Mesh


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("deform", help="deform a mesh with one method",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mesh", metavar="MESH", help="mesh file, model:sfm / model:PATH.npz, or libigl:knight / "
                   "libigl:bust")
    p.add_argument("--method", required=True, help="deformer name (see `igl-face plugins --kind deformer`)")
    p.add_argument("--handles", metavar="H", help="handles (.json or .dmat selection); required "
                   "except for model: and libigl: cases")
    p.add_argument("--out", required=True, metavar="OUT", help="deformed mesh (.obj, .off, .ply, .stl)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="method parameter")
    p.add_argument("--move", action="append", default=[], metavar="GROUP=DX,DY,DZ",
                   help="translate a handle group's targets")
    p.add_argument("--info", metavar="JSON", help="also write the solve's diagnostics (e.g. face-ik's "
                   "coefficients) to this JSON file")
    p.set_defaults(func=run_deform)

    c = sub.add_parser("compare", help="run every deformer on one case and write a report",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("mesh", metavar="MESH", help="mesh file, model:sfm / model:PATH.npz, or libigl:knight / "
                   "libigl:bust")
    c.add_argument("--handles", metavar="H", help="handles (.json or .dmat selection)")
    c.add_argument("--out", required=True, metavar="DIR",
                   help="folder for report.json, report.md, report.png")
    c.add_argument("--methods", help="comma-separated deformer names (default: all registered)")
    c.add_argument("--param", action="append", default=[], metavar="METHOD.KEY=VALUE",
                   help="a method's parameter")
    c.add_argument("--move", action="append", default=[], metavar="GROUP=DX,DY,DZ",
                   help="translate a handle group's targets")
    c.add_argument("--max-faces", type=int, default=8000, help="decimate larger meshes for the picture")
    c.add_argument("--view", help="look at the meshes from this axis: +x, +y, +z, or (written --view=-z) "
                   "-x, -y, -z "
                   "(default: chosen from the mesh's shape)")
    c.set_defaults(func=run_compare)


def parse_moves(items: list[str]) -> dict[int, np.ndarray]:
    """``["g=dx,dy,dz", ...]`` -> ``{g: (3,) float64}``."""
    out: dict[int, np.ndarray] = {}
    for item in items:
        g, sep, vec = item.partition("=")
        try:
            d = np.array([float(x) for x in vec.split(",")])
            group = int(g)
        except ValueError:
            d, group = np.zeros(0), 0
        if not sep or d.shape != (3,) or not np.isfinite(d).all():
            raise HandleError(f"--move {item!r}: expected GROUP=DX,DY,DZ (an integer and three numbers)")
        out[group] = d
    return out


def load_case(spec: str, handles_path: str | None, moves: list[str]) -> tuple[Mesh, Handles, list[str], str]:
    """The mesh and handles named on the command line, the input files, and a case label."""
    from igl_face.deform.compare import libigl_setup

    inputs: list[str] = []
    if spec.startswith("libigl:"):
        mesh, handles = libigl_setup(spec.split(":", 1)[1])
        if handles_path:
            handles = Handles.load(handles_path, mesh.V, mesh.F)
    else:
        if spec.startswith("model:"):
            from igl_face.fitting.model_io import load_model

            name = spec.split(":", 1)[1]
            if not name:
                raise IglFaceError("MESH 'model:' needs a model name or .npz path, e.g. model:sfm")
            if os.path.exists(name):
                inputs.append(name)
            if not handles_path:
                from igl_face.deform.compare import model_face_setup

                mesh, handles = model_face_setup(load_model(name))
                return translate_case(mesh, handles, moves, inputs, spec)
            mesh = load_model(name).mesh()
        else:
            from igl_face.mesh import load_mesh

            if not os.path.isfile(spec):
                raise IglFaceError(f"mesh file {spec!r} does not exist")
            mesh = load_mesh(spec)
            inputs.append(spec)
        if not handles_path:
            raise HandleError(f"{spec}: give the handles with --handles H (.json or .dmat)")
        if not os.path.isfile(handles_path):
            raise HandleError(f"handle file {handles_path!r} does not exist")
        handles = Handles.load(handles_path, mesh.V, mesh.F)
    if handles_path:
        inputs.append(handles_path)
    return translate_case(mesh, handles, moves, inputs, spec)


def translate_case(mesh: Mesh, handles: Handles, moves: list[str], inputs: list[str],
                   spec: str) -> tuple[Mesh, Handles, list[str], str]:
    if moves:
        handles = handles.translated(parse_moves(moves))
    return mesh, handles, inputs, spec


def run_deform(args: argparse.Namespace) -> int:
    from igl_face.deform.compare import measure
    from igl_face.mesh import save_mesh
    from igl_face.registry import registry

    refuse_overwrite(args.out, args.mesh if os.path.exists(args.mesh) else None, args.handles)
    if args.info:
        refuse_overwrite(args.info, args.mesh if os.path.exists(args.mesh) else None, args.handles, args.out)
    params = plugin_params("deformer", args.method, args.param)
    deformer = registry.create("deformer", args.method, **params)
    mesh, handles, inputs, _ = load_case(args.mesh, args.handles, args.move)
    for i in inputs:
        refuse_overwrite(args.out, i)
    t0 = time.perf_counter()
    prepared = deformer.prepare(mesh, handles)
    t1 = time.perf_counter()
    V = prepared.solve(handles.targets)
    t2 = time.perf_counter()
    save_mesh(mesh.with_vertices(V), args.out)
    m = measure(mesh, handles, handles.targets, V)
    info = prepared.info
    if args.info:
        from igl_face.jsonable import jsonable

        doc = {"method": args.method, "params": jsonable(deformer.get_params()),
               "prepare_seconds": t1 - t0, "solve_seconds": t2 - t1, **m, "info": jsonable(info)}
        write_text(args.info, json.dumps(doc, indent=2) + "\n")
    print(f"{args.method}: {mesh.n_vertices} vertices, {handles.k} handles; prepare {t1 - t0:.3g} s, "
          f"solve {t2 - t1:.3g} s; largest handle error {m['handle_error']:.3g} "
          f"({m['handle_error_relative']:.3g} of the diagonal); wrote {args.out}")
    if "identity" in info and "expression" in info:
        print("identity coefficients: " + " ".join(f"{x:.3f}" for x in np.asarray(info["identity"])))
        print("expression coefficients: " + " ".join(f"{x:.3f}" for x in np.asarray(info["expression"])))
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from igl_face.deform.compare import compare, format_number, write_report

    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else None
    from igl_face.registry import registry

    params = {m: registry.get("deformer", m).parse_params(t) for m, t in grouped_params(args.param).items()}
    if args.max_faces < 4:
        raise IglFaceError("--max-faces must be at least 4")
    if args.view:
        from igl_face.deform.render import axis_camera

        axis_camera(args.view)
    out = os.path.expanduser(args.out)
    for i in (args.mesh, args.handles):
        if i and os.path.exists(i):
            refuse_overwrite(out, i)
    mesh, handles, inputs, case = load_case(args.mesh, args.handles, args.move)
    report = compare(mesh, handles, methods=methods, params=params, case=case)
    paths = write_report(report, out, inputs=inputs, max_faces=args.max_faces, view=args.view)
    for name, r in report.results.items():
        m = {k: format_number(r.metrics[k]) for k in ("solve_seconds", "handle_error", "arap_energy")}
        print(f"{name}: solve {m['solve_seconds']} s, handle error {m['handle_error']}, "
              f"ARAP energy {m['arap_energy']}")
    for name, why in report.skipped.items():
        print(f"{name}: skipped: {why}", file=sys.stderr)
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
