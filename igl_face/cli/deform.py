"""``igl-face deform`` and ``igl-face compare``: deform a mesh with one method, or compare them all.

::

    igl-face deform MESH --method NAME --handles H --out OUT.obj [--param key=value ...]
    igl-face compare MESH --handles H --out DIR [--methods a,b] [--param method.key=value ...]

``MESH`` is a mesh file (OBJ, OFF, PLY, STL); a fitted face (``fit``'s ``DIR/fit.json``, or its
``DIR/mesh.obj`` beside it), which is a model instance, so that ``face-ik`` applies; ``model:sfm``
or ``model:PATH.npz`` for the mean face of a morphable model, also an instance (give its handles
as JSON; without ``--handles`` the model-face case of ``igl_face.deform.compare.model_face_setup``
is used: ten landmark handles and a smile); or ``libigl:knight`` / ``libigl:bust`` for the libigl
tutorial set-ups from the shared data (their selection files and tutorial motions; no
``--handles`` needed).
``H`` is a handle file (``.json``, or a libigl selection ``.dmat`` whose targets are the rest
positions); ``--move GROUP=dx,dy,dz`` translates one handle group's targets (``--move=-1=dx,dy,dz``: every
group not moved otherwise). Parameter values are read by each plugin's schema (``10``, ``1e-3``,
``true``, ``spokes``, ``none``; ``igl-face plugins``). Outputs are written atomically and never
replace an input.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from igl_face.cli.options import count, number
from igl_face.cli.params import grouped_params, plugin_params
from igl_face.deform.handles import Handles
from igl_face.errors import HandleError, IglFaceError, MeshError
from igl_face.files import check_input_file, check_output_folder, display_path, refuse_overwrite, write_text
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

    c = sub.add_parser("compare", help="run deformers (and variants) on one case, rank them, write a report; "
                       "write or check a regression reference",
                       description=__doc__ + COMPARE_DOC,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("mesh", metavar="MESH", help="mesh file, model:sfm / model:PATH.npz, or libigl:knight / "
                   "libigl:bust")
    c.add_argument("--handles", metavar="H", help="handles (.json or .dmat selection)")
    c.add_argument("--out", metavar="DIR", help="folder for report.json, report.md, report.png "
                   "(required unless --write-reference or --check)")
    c.add_argument("--methods", help="comma-separated deformers or variants, one parameter each: "
                   "arap,arap@iterations=50,laplacian@rotations=blend (default: all registered)")
    c.add_argument("--method", action="append", default=[], metavar="NAME@KEY=VALUE,...",
                   help="one more method or variant, with any number of parameters (repeatable)")
    c.add_argument("--param", action="append", default=[], metavar="METHOD.KEY=VALUE",
                   help="a parameter for every variant of a method")
    c.add_argument("--move", action="append", default=[], metavar="GROUP=DX,DY,DZ",
                   help="translate a handle group's targets")
    c.add_argument("--rank-by", default="angle", choices=list(_rank_names()),
                   help="the verdict's criterion (default: angle distortion, which no method minimises by "
                   "construction)")
    c.add_argument("--colour", "--color", dest="colour", default="angle",
                   choices=["displacement", "arap", "area", "angle"],
                   help="colour the faces by this per-face distortion (default: angle)")
    c.add_argument("--save-meshes", action="store_true",
                   help="also write each result as DIR/meshes/LABEL.obj")
    c.add_argument("--write-reference", metavar="REF.json",
                   help="store every method's result (float32 vertices, compressed), parameters and "
                   "library versions as a regression reference")
    c.add_argument("--sketch", action="store_true",
                   help="with --write-reference: keep only a random projection of each result (a distance "
                   "over all vertices; nothing that gives the mesh back, for meshes you may not copy)")
    c.add_argument("--check", metavar="REF.json", help="re-run the reference's methods (or --methods) and "
                   "exit 1 naming each method that moved beyond the tolerance, and by how much")
    c.add_argument("--tolerance", type=number(0, 1, lo_open=True), metavar="T",
                   help="largest allowed vertex distance from the reference, relative to the "
                   "bounding-box diagonal (default: the reference's, 1e-6)")
    c.add_argument("--max-faces", type=count(4, 10_000_000), default=8000,
                   help="decimate larger meshes for the picture (4 to 10 million, default 8000)")
    c.add_argument("--view", help="one view from this axis: +x, +y, +z, or (written --view=-z) -x, -y, -z "
                   "(default: a front and a side view, the mesh's up axis up)")
    c.set_defaults(func=run_compare)
    register_suite(sub)


def register_suite(sub: argparse._SubParsersAction) -> None:
    from igl_face.deform import suite

    s = sub.add_parser("compare-suite", help="run a suite of comparison cases; one summary; with --check the "
                       "regression run of the collection", description=suite.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("suite", metavar="SUITE.toml",
                   help="the suite: [[case]] mesh/handles/methods, [[folder]] path")
    s.add_argument("--out", required=True, metavar="DIR", help="folder for CASE/report.* and summary.md, "
                   "summary.json, summary.png")
    mode = s.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="check each case against its reference (exit 1 "
                      "naming every case and method that moved)")
    mode.add_argument("--write-references", action="store_true", help="write each case's reference")
    s.add_argument("--colour", "--color", dest="colour", default="angle",
                   choices=["displacement", "arap", "area", "angle"], help="per-face colour of the pictures")
    s.add_argument("--workers", type=int, help="processes (default: the number of CPUs)")
    s.add_argument("--max-faces", type=count(4, 10_000_000), default=8000,
                   help="decimate larger meshes for the pictures")
    s.set_defaults(func=run_suite_command)


def run_suite_command(args: argparse.Namespace) -> int:
    from concurrent.futures import ProcessPoolExecutor

    from igl_face.deform.suite import default_executor, load_suite, run_suite

    if args.workers is not None and args.workers < 1:
        raise IglFaceError(f"--workers {args.workers}: expected at least 1")
    if not os.path.isfile(args.suite):
        raise IglFaceError(f"suite file {args.suite!r} does not exist")
    refuse_overwrite(args.out, args.suite)
    suite = load_suite(args.suite)
    case_files = [f for c in suite.cases for f in (c.mesh, c.handles) if f and os.path.exists(f)]
    check_output_folder(args.out, [args.suite, *case_files], f"--out {display_path(args.out)}")
    mode = "check" if args.check else "write" if args.write_references else "report"

    def executor(n: int):  # noqa: ANN202
        if args.workers is None:
            return default_executor(n)
        import multiprocessing

        return ProcessPoolExecutor(max_workers=min(args.workers, n),
                                   mp_context=multiprocessing.get_context("spawn"))

    doc = run_suite(suite, args.out, mode=mode, colour=args.colour, max_faces=args.max_faces,
                    executor=executor)
    for c in doc["cases"]:
        if c.get("error"):
            print(f"{c['case']}: ERROR: {c['error']}", file=sys.stderr)
            continue
        rk = c["verdict"]["ranking"]
        print(f"{c['case']}: {', '.join(rk) or 'no method met its handles'}"
              + (f"; failed: {', '.join(c['failed'])}" if c["failed"] else ""))
    for m in doc["moved"]:
        print(f"MOVED {m['case']}: {m['message']}", file=sys.stderr)
    if mode == "check":
        print(f"check: {len(doc['cases'])} cases, {len(doc['moved'])} methods moved or changed")
    print(f"wrote {os.path.join(args.out, 'summary.md')}, summary.json, summary.png")
    return int(doc["status"])


COMPARE_DOC = """
compare: the verdict ranks the methods that meet their handles by --rank-by; a method that misses
its handles beyond its declared tolerance, or crashes, is failed (exit status 1), one that does not
apply is skipped (named in the report). Regression: --write-reference REF.json stores the results;
--check REF.json re-runs and exits 1 naming each method that moved beyond the tolerance.
"""


def _rank_names() -> list[str]:
    from igl_face.deform.compare import RANK_BY

    return list(RANK_BY)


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
            check_input_file(spec, MeshError)
            mesh = _mesh_or_fit(spec)
            inputs.append(spec)
        if not handles_path:
            raise HandleError(f"{spec}: give the handles with --handles H (.json or .dmat)")
        if not os.path.isfile(handles_path):
            raise HandleError(f"handle file {handles_path!r} does not exist")
        handles = Handles.load(handles_path, mesh.V, mesh.F)
    if handles_path:
        inputs.append(handles_path)
    return translate_case(mesh, handles, moves, inputs, spec)


def _mesh_or_fit(spec: str) -> Mesh:
    """A mesh file, or a fitted face: ``fit.json`` itself, or a mesh file with a ``fit.json`` beside
    it whose fitted shape it is (``fit``'s ``mesh.obj``): then the mesh is a model instance."""
    from igl_face.fitting.result import load_fit_instance
    from igl_face.mesh import load_mesh

    if spec.lower().endswith(".json"):
        inst = load_fit_instance(spec)
        return inst.model.mesh(inst.identity, inst.expression)
    mesh = load_mesh(spec)
    beside = os.path.join(os.path.dirname(os.path.abspath(spec)), "fit.json")
    if os.path.isfile(beside):
        inst = load_fit_instance(beside)
        if inst.model.n_vertices == mesh.n_vertices and np.array_equal(inst.model.faces, mesh.F):
            # the OBJ holds the shape rounded to its text precision: take the fit's exact shape
            fitted = inst.model.mesh(inst.identity, inst.expression)
            if np.abs(fitted.V - mesh.V).max() <= 1e-6 * fitted.bbox_diagonal:
                return fitted
    return mesh


def translate_case(mesh: Mesh, handles: Handles, moves: list[str], inputs: list[str],
                   spec: str) -> tuple[Mesh, Handles, list[str], str]:
    if moves:
        from igl_face.deform.handles import check_reach

        handles = handles.translated(parse_moves(moves))
        check_reach(mesh.V, handles.targets, "--move")
    return mesh, handles, inputs, spec


def run_deform(args: argparse.Namespace) -> int:
    from igl_face.deform.compare import measure
    from igl_face.files import MESH_EXTENSIONS, StagedOutputs, check_outputs
    from igl_face.mesh import save_mesh
    from igl_face.registry import registry

    mesh_input = args.mesh if os.path.exists(args.mesh) else None
    outs = [args.out, *([args.info] if args.info else [])]
    check_outputs(outs, [mesh_input, args.handles], extensions={args.out: MESH_EXTENSIONS,
                                                                args.info: (".json",)})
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
    V = np.asarray(V, np.float64)
    if V.shape != (mesh.n_vertices, 3) or not np.isfinite(V).all():
        raise IglFaceError(f"{args.method}: the solve gave no finite result for these handles "
                           f"(targets too far away?); nothing was written")
    m = measure(mesh, handles, handles.targets, V)
    info = prepared.info
    with StagedOutputs() as stage:  # the mesh and its diagnostics: both or neither
        save_mesh(mesh.with_vertices(V), stage.path_for(args.out))
        if args.info:
            from igl_face.jsonable import jsonable

            doc = {"method": args.method, "params": jsonable(deformer.get_params()),
                   "prepare_seconds": t1 - t0, "solve_seconds": t2 - t1, **m, "info": jsonable(info)}
            write_text(stage.path_for(args.info), json.dumps(doc, indent=2) + "\n")
    print(f"{args.method}: {mesh.n_vertices} vertices, {handles.k} handles; prepare {t1 - t0:.3g} s, "
          f"solve {t2 - t1:.3g} s; largest handle error {m['handle_error']:.3g} "
          f"({m['handle_error_relative']:.3g} of the diagonal); wrote {display_path(args.out)}")
    if "identity" in info and "expression" in info:
        print("identity coefficients: " + " ".join(f"{x:.3f}" for x in np.asarray(info["identity"])))
        print("expression coefficients: " + " ".join(f"{x:.3f}" for x in np.asarray(info["expression"])))
    return 0


def compare_methods(methods: str | None, method: list[str]) -> list | None:
    """The ``MethodSpec`` list of ``--methods`` and ``--method``, or ``None`` for every deformer."""
    from igl_face.deform.compare import parse_method, parse_method_list

    if methods is None and not method:
        return None
    specs = parse_method_list(methods) if methods else []
    return specs + [parse_method(m) for m in method]


def run_compare(args: argparse.Namespace) -> int:
    from igl_face.deform.compare import compare, format_number, write_report
    from igl_face.deform.reference import check_reference, load_reference, write_reference
    from igl_face.registry import registry

    if not (args.out or args.write_reference or args.check):
        raise IglFaceError("compare: give --out DIR, --write-reference REF.json or --check REF.json")
    if args.check and args.write_reference:
        raise IglFaceError("compare: --check and --write-reference go in separate runs")
    if args.tolerance is not None and not (np.isfinite(args.tolerance) and args.tolerance > 0):
        raise IglFaceError(f"--tolerance {args.tolerance!r}: expected a positive number")
    specs = compare_methods(args.methods, args.method)
    params = {m: registry.get("deformer", m).parse_params(t) for m, t in grouped_params(args.param).items()}
    if args.max_faces < 4:
        raise IglFaceError("--max-faces must be at least 4")
    if args.view:
        from igl_face.deform.render import axis_camera

        axis_camera(args.view)
    given = [i for i in (args.mesh, args.handles) if i and os.path.exists(i)]
    out = os.path.expanduser(args.out) if args.out else None
    if out:
        for i in given:
            refuse_overwrite(out, i)
        check_output_folder(out, [*given, args.check], f"--out {display_path(out)}")
    ref = load_reference(args.check) if args.check else None
    if args.write_reference:
        refuse_overwrite(args.write_reference, *given)
        parent = os.path.dirname(os.path.abspath(args.write_reference))
        if not os.path.isdir(parent):
            raise IglFaceError(f"--write-reference {args.write_reference!r}: folder {parent!r} "
                               "does not exist")
    mesh, handles, inputs, case = load_case(args.mesh, args.handles, args.move)
    if ref is not None:
        if params:
            raise IglFaceError("compare --check: the reference holds each method's parameters; "
                               "--param does not apply (write a new reference instead)")
        report, devs = check_reference(mesh, handles, ref, methods=specs, tolerance=args.tolerance, case=case)
        report.rank_by = args.rank_by
    else:
        report = compare(mesh, handles, methods=specs, params=params, case=display_path(case),
                         rank_by=args.rank_by,
                         timing=not (args.write_reference and not out))
        devs = []
    if out:
        paths = write_report(report, out, inputs=inputs, max_faces=args.max_faces, view=args.view,
                             colour=args.colour, save_meshes=args.save_meshes)
        print("wrote " + ", ".join(display_path(p) for p in paths.values() if not str(p).endswith(".obj"))
              + (f" and {len(report.results)} meshes in {os.path.join(out, 'meshes')}"
                 if args.save_meshes else ""))
    if ref is None:
        v = report.verdict()
        for i, name in enumerate(v["ranking"], 1):
            r = report.results[name]
            m = {k: format_number(report.shown_value(name, k))
                 for k in (v["metric"], "handle_error_relative")}
            print(f"{i}. {name}: {v['metric']} {m[v['metric']]}, handle error "
                  f"{m['handle_error_relative']} of the diagonal"
                  + (" (approximate handles)" if r.status == "approximate" else ""))
    for name, why in report.all_failed.items():
        print(f"{name}: FAILED: {why}", file=sys.stderr)
    for name, why in report.skipped.items():
        print(f"{name}: skipped: {why}", file=sys.stderr)
    if args.write_reference:
        p = write_reference(report, args.write_reference, inputs=inputs,
                            store="sketch" if args.sketch else "vertices",
                            **({"tolerance": args.tolerance} if args.tolerance else {}))
        print(f"wrote reference {p} ({len(report.methods)} methods)")
    status = 1 if report.all_failed and ref is None else 0
    if ref is not None:
        bad = [d for d in devs if d.failed]
        for d in devs:
            print(("MOVED " if d.failed else "ok    ") + d.message,
                  file=sys.stderr if d.failed else sys.stdout)
        print(f"check {args.check}: {len(devs) - len(bad)} of {len(devs)} methods match"
              + (f"; {len(bad)} moved or changed: " + ", ".join(d.label for d in bad) if bad else ""))
        status = 1 if bad else 0
    return status
