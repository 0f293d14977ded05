"""``igl-face info``, ``igl-face clean`` and ``igl-face simplify``: look at, repair and decimate meshes."""

from __future__ import annotations

import argparse
import json
from typing import Any

from igl_face.files import refuse_overwrite
from igl_face.mesh import load_mesh, save_mesh


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="counts, bounding box, manifoldness, holes and components of a mesh")
    p.add_argument("mesh", help="OBJ, OFF, PLY or STL file")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run_info)

    p = sub.add_parser("clean", help="repair a mesh (duplicates, null faces, non-manifold parts, holes)")
    p.add_argument("input", help="mesh to repair")
    p.add_argument("output", help="where to write the repaired mesh (format by extension)")
    p.add_argument("--merge-tolerance", type=float, default=0.0, metavar="D",
                   help="merge vertices closer than D (default 0: exact duplicates)")
    p.add_argument("--close-holes", type=int, metavar="N", help="close holes of at most N edges")
    p.add_argument("--min-component", type=int, metavar="N", help="remove components with fewer than N faces")
    p.add_argument("--handles", metavar="FILE", help="handles (.json or .dmat) to carry to the repaired mesh")
    p.add_argument("--handles-out", metavar="FILE", help="where to write the carried handles (JSON)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run_clean)

    p = sub.add_parser("simplify", help="decimate a mesh by quadric edge collapse")
    p.add_argument("input", help="mesh to decimate")
    p.add_argument("output", help="where to write the coarse mesh (format by extension)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--faces", type=int, metavar="N", help="target number of faces")
    g.add_argument("--ratio", type=float, metavar="R", help="fraction of the faces to keep, in (0, 1]")
    p.add_argument("--aggressiveness", type=float, default=7.0,
                   help="higher is faster, lower keeps the shape better (default 7)")
    p.add_argument("--preserve-border", action="store_true", help="never collapse edges on an open border")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run_simplify)


def _print_table(d: dict[str, Any]) -> None:
    w = max(len(k) for k in d)
    for k, v in d.items():
        if isinstance(v, list) and len(v) > 8:
            v = [*v[:8], f"... ({len(v)} in all)"]
        if isinstance(v, float):
            v = f"{v:.6g}"
        print(f"{k:<{w}}  {v}")


def run_info(args: argparse.Namespace) -> int:
    from igl_face.mesh.topology import mesh_info

    info = mesh_info(load_mesh(args.mesh))
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_table(info)
    return 0


def run_clean(args: argparse.Namespace) -> int:
    from igl_face.errors import IglFaceError
    from igl_face.mesh.cleanup import carry_handles, clean_mesh

    refuse_overwrite(args.output, args.input, args.handles)
    if args.handles_out:
        if not args.handles:
            raise IglFaceError("--handles-out needs --handles")
        refuse_overwrite(args.handles_out, args.input, args.handles, args.output)
    mesh = load_mesh(args.input)
    handles = None
    if args.handles:
        from igl_face.deform.handles import Handles

        handles = Handles.load(args.handles, mesh.V, mesh.F)
    result = clean_mesh(mesh, merge_tolerance=args.merge_tolerance, close_holes=args.close_holes,
                        min_component_faces=args.min_component)
    carried = carry_handles(handles, result.vertex_map) if handles is not None else None
    save_mesh(result.mesh, args.output)
    report = result.report()
    report["output"] = args.output
    if carried is not None and args.handles_out:
        from igl_face.deform import handles_io

        handles_io.write(args.handles_out, carried, result.mesh.F)
        report["handles_output"] = args.handles_out
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{'step':<30}  {'vertices':>17}  {'faces':>17}")
    for s in report["steps"]:
        extra = {k: v for k, v in s.items() if k not in ("step", "vertices", "faces")}
        more = "  " + ", ".join(f"{k}={v}" for k, v in extra.items()) if extra else ""
        line = (f"{s['step']:<30}  {s['vertices'][0]:>8}->{s['vertices'][1]:<8}  "
                f"{s['faces'][0]:>8}->{s['faces'][1]:<8}{more}")
        print(line.rstrip())
    b, a = report["before"], report["after"]
    for key in ("boundary_loops", "components", "non_manifold_edges", "non_manifold_vertices"):
        print(f"{key:<30}  {b[key]:>8}->{a[key]}")
    print(f"wrote {args.output}")
    if "handles_output" in report:
        print(f"wrote {args.handles_out}")
    return 0


def run_simplify(args: argparse.Namespace) -> int:
    from igl_face.mesh.simplify import simplify_mesh

    refuse_overwrite(args.output, args.input)
    mesh = load_mesh(args.input)
    result = simplify_mesh(mesh, target_faces=args.faces, ratio=args.ratio,
                           aggressiveness=args.aggressiveness, preserve_border=args.preserve_border)
    save_mesh(result.mesh, args.output)
    report = {"input": {"vertices": mesh.n_vertices, "faces": mesh.n_faces}, "output": args.output,
              **result.report()}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{mesh.n_vertices} vertices, {mesh.n_faces} faces -> {result.mesh.n_vertices} vertices, "
              f"{result.mesh.n_faces} faces ({result.collapses} edge collapses)")
        print(f"wrote {args.output}")
    return 0
