"""Mesh input, repair and decimation at ~100k vertices, against raw pymeshlab and libigl in the same run.

    python benchmarks/mesh.py [--n 317] [--repeat 3]

Writes a bumpy (n x n)-vertex grid in every format to a temporary folder, then times (best of
``--repeat``) igl-face's reader against ``pymeshlab.MeshSet.load_new_mesh`` and
``igl.read_triangle_mesh`` on the same valid files, ``clean_mesh`` against the same pymeshlab
filters called directly, and ``simplify_mesh`` against ``fast_simplification.simplify`` alone.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from igl_face.mesh import Mesh
from igl_face.mesh import io as meshio
from igl_face.mesh.cleanup import clean_mesh
from igl_face.mesh.samples import grid
from igl_face.mesh.simplify import simplify_mesh


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            fn()
        times.append(time.perf_counter() - t)
    return min(times)


def surface(n: int) -> tuple[np.ndarray, np.ndarray]:
    UV, F = grid(n - 1, n - 1)
    x, y = UV[:, 0] * 2 - 1, UV[:, 1] * 2 - 1
    z = 0.1 * np.sin(7 * x) * np.cos(5 * y) + 0.05 * np.exp(-8 * (x**2 + y**2))
    return np.c_[x, y, z], F


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=317, help="grid side (n*n vertices; default 317: ~100k)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    import fast_simplification
    import igl
    import pymeshlab

    V, F = surface(args.n)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        files = {
            "OBJ": (Path(d) / "m.obj", {}),
            "OFF": (Path(d) / "m.off", {}),
            "PLY ascii": (Path(d) / "a.ply", {"binary": False}),
            "PLY binary": (Path(d) / "b.ply", {}),
            "STL binary": (Path(d) / "b.stl", {}),
            "STL ascii": (Path(d) / "a.stl", {"binary": False}),
        }
        for label, (p, kw) in files.items():
            meshio.write(p, V, F, **kw)
            ours = best(lambda p=p: meshio.read(p), args.repeat)

            def ml_load(p=p):
                ms = pymeshlab.MeshSet()
                ms.load_new_mesh(str(p))
                ms.current_mesh().vertex_matrix()

            ml = best(ml_load, args.repeat)
            ig = best(lambda p=p: igl.read_triangle_mesh(str(p)), args.repeat)
            size = p.stat().st_size / 2**20
            rows.append((f"load {label} ({size:.1f} MB)", ours, ml, ig))

    mesh = Mesh(V, F)
    ours = best(lambda: clean_mesh(mesh, summarize=False), args.repeat)
    ours_sum = best(lambda: clean_mesh(mesh), args.repeat)

    def ml_clean():
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(np.array(V), F.astype(np.int32)))
        ms.meshing_remove_duplicate_vertices()
        ms.meshing_remove_duplicate_faces()
        ms.meshing_remove_null_faces()
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_remove_unreferenced_vertices()
        ms.current_mesh().vertex_matrix()

    ml = best(ml_clean, args.repeat)
    rows.append(("clean (vertex_map, no summary)", ours, ml, None))
    rows.append(("clean (with mesh_info before/after)", ours_sum, ml, None))
    target = len(F) // 10
    ours = best(lambda: simplify_mesh(mesh, target_faces=target), args.repeat)
    raw = best(lambda: fast_simplification.simplify(np.array(V), F, target_count=target), args.repeat)
    rows.append((f"simplify to {target} faces (with vertex_map)", ours, raw, None))

    print(f"mesh: {len(V)} vertices, {len(F)} faces; best of {args.repeat}, seconds")
    print(f"{'operation':<44} {'igl-face':>9} {'baseline':>9} {'igl.read':>9}  baseline is")
    for label, a, b, c in rows:
        base = "fast_simplification.simplify" if label.startswith("simplify") else "pymeshlab"
        cc = f"{c:9.3f}" if c is not None else f"{'':>9}"
        print(f"{label:<44} {a:9.3f} {b:9.3f} {cc}  {base}")


if __name__ == "__main__":
    main()
