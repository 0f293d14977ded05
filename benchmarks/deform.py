"""Deformation benchmark: every registered deformer against raw libigl, in the same run.

    python benchmarks/deform.py [--sizes 3500,28000,112000] [--repeat 5] [--iterations 10]
    python benchmarks/deform.py --table convergence [--cases bust,face,bunny] [--budget 60]

Meshes: pymeshlab's sample bunny (28k vertices), decimated (pymeshlab's quadric edge collapse
with a quality threshold) and then upsampled with igl.upsample to the requested sizes
(``mesh_of_size``). Handles: about 10% of the vertices, in two groups as in the libigl
tutorials, the lowest 5% (fixed) and the highest 5% (rotated by 20 degrees and moved by 10% of
the bounding-box diagonal); a second set of targets adds a per-vertex perturbation, so that no
group moves rigidly ("arbitrary targets").

Columns: prepare and solve seconds (medians of ``--repeat`` runs after a warm-up, or minima
with ``--stat min``), per-iteration
seconds for iterative methods, and the first call in this process (prepare + solve, which
includes numba's compile or cache load); ratios are libigl's time over ours (above 1: faster),
except ``prepare / libigl`` (ours over libigl's: below 1 is faster). Baselines:
``igl.arap_precomputation`` / ``igl.arap_solve`` (the same iteration count, spokes-and-rims),
``igl.min_quad_with_fixed_precompute`` / ``_solve`` with the biharmonic operator
``L M^-1 L``, and ``igl.harmonic(k=2)`` (a one-shot call that factorises every time). A ratio is
printed only where libigl does the same work (``BASELINES``: ARAP against libigl's ARAP, biharmonic
against libigl's biharmonic solve); the rotated Laplacian has no libigl counterpart and its solves
get none, but its prepare factorises the biharmonic system and is compared with libigl's precompute
(``PREPARE_BASELINES``). The per-iteration ratio is of ``acceleration="none"`` (one local/global
iteration, libigl's work); ``--arap-acceleration lbfgs`` times the default's iterations instead.
Both sides of a ratio are timed the same number of times with the same statistic, and a
per-iteration time divides a solve by the iterations that solve ran (as the method reports them;
libigl's ``arap_solve`` always runs ``max_iter``).
The convergence table (``--table convergence``, ``benchmarks/arap_convergence.py``) gives, for
libigl's ``arap_solve`` and each ARAP setting, the time and iterations from a prepared solver to
within 1e-3 and 1e-5 of the converged energy on the shared bust (``decimated-max.obj``),
``face.obj`` (``IGL_FACE_DATA``) and the bunny subdivided to 112k vertices, each with a large drag;
then warm-started drags (small steps from the last converged shape).
Face IK runs on the Surrey Face Model (3448 vertices, 10 landmark handles) when the model is
available (``IGL_FACE_DATA``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import igl
import numpy as np
import scipy.sparse as sp

import igl_face as ig
from igl_face.registry import registry

STAT: Callable[[list[float]], float] = statistics.median
ARAP_ACCELERATION = "none"

BASELINES = {"arap": "arap", "biharmonic": "biharmonic"}
"""Our method -> the libigl baseline doing the same work (no entry: no ratio)."""

PREPARE_BASELINES = {"laplacian": "biharmonic"}
"""Methods without a libigl counterpart whose ``prepare`` factorises the same system as one:
Laplacian editing's normal equations are the biharmonic ``L M^-1 L`` (its prepare also builds
the rotation fits' scatter and the rigid-group responses), so its prepare is compared with
libigl's ``min_quad_with_fixed_precompute`` of that matrix; its solves get no ratio."""


def timed(fn: Callable[[], object], repeat: int) -> float:
    """Median (or, with ``--stat min``, fastest) wall time of ``repeat`` calls, after a warm-up."""
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return STAT(ts)


def bunny() -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    path = Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "bunny.obj"
    if not path.exists():
        sys.exit(f"pymeshlab's sample bunny is not at {path}")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(path))
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def decimate(V: np.ndarray, F: np.ndarray, n: float) -> tuple[np.ndarray, np.ndarray]:
    """About ``n`` vertices by pymeshlab's quadric edge collapse, keeping the topology and refusing
    collapses that make poorly shaped triangles (``qualitythr``)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=round(len(F) * n / len(V)),
                                                preservetopology=True, qualitythr=0.6)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def mesh_of_size(V: np.ndarray, F: np.ndarray, size: int) -> ig.Mesh:
    """The bunny at about ``size`` vertices: decimated first (``decimate``), then subdivided with
    ``igl.upsample`` (each subdivision splits every triangle into four similar ones, about 4x the
    vertices), so that the triangles keep the shapes of a decimated 28k mesh (smallest angle about
    10 degrees). Decimating a subdivided mesh instead leaves slivers (at 173k, fast-simplification
    of the 449k mesh: angles of 1e-13 degrees, cotangent weights of 1e14, Voronoi areas of 1e-24,
    so ``L M^-1 L`` is not numerically positive definite and libigl's precompute fails too)."""
    steps = 0
    while len(V) * 4**steps < 0.95 * size:
        steps += 1
    if len(V) * 4**steps > 1.05 * size:
        V, F = decimate(V, F, size / 4**steps)
    for _ in range(steps):
        V, F = igl.upsample(V, F)
    return ig.Mesh(V, F)


def handle_setup(mesh: ig.Mesh) -> tuple[ig.Handles, np.ndarray, np.ndarray]:
    """Handles (two groups, 10% of vertices), rigid-group targets and arbitrary targets."""
    V = mesh.V
    n = len(V)
    order = np.argsort(V[:, 1], kind="stable")
    k = max(1, n // 20)
    fixed, moved = order[:k], order[-k:]
    b = np.concatenate([fixed, moved])
    groups = np.r_[np.zeros(k, np.int64), np.ones(k, np.int64)]
    th = np.radians(20)
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    c = V[moved].mean(axis=0)
    rigid = V[b].copy()
    rigid[k:] = (V[moved] - c) @ R.T + c + np.array([0.1, 0.0, 0.0]) * mesh.bbox_diagonal
    rng = np.random.default_rng(0)
    arbitrary = rigid + 0.005 * mesh.bbox_diagonal * rng.normal(size=rigid.shape)
    return ig.Handles.from_vertices(b, rigid, groups=groups), rigid, arbitrary


def bench_deformer(name: str, mesh: ig.Mesh, handles: ig.Handles, rigid: np.ndarray,
                   arbitrary: np.ndarray, repeat: int, iterations: int) -> dict:
    cls = registry.get("deformer", name)
    if "needs_model" in cls.capabilities:
        return {"skip": "needs a morphable-model instance; the bunny is not one (see the Face IK row)"}
    # ARAP: the plain iteration, a fixed count (libigl's work); the others keep their defaults
    params = {"iterations": iterations, "acceleration": ARAP_ACCELERATION, "energy_tolerance": None} \
        if name == "arap" else {}
    deformer = registry.create("deformer", name, **params)
    t = time.perf_counter()
    try:
        prepared = deformer.prepare(mesh, handles)
        prepared.solve(rigid)
    except ig.IglFaceError as exc:
        return {"skip": f"cannot apply: {exc}"}
    first = time.perf_counter() - t
    prep = timed(lambda: deformer.prepare(mesh, handles), max(1, min(repeat, 3)))
    solve_rigid = timed(lambda: prepared.solve(rigid), repeat)
    prepared.solve(arbitrary)
    solve_any = timed(lambda: prepared.solve(arbitrary), repeat)
    per_it = None
    its = prepared.info.get("iterations")  # what the timed (arbitrary-target) solve ran
    if "iterative" in cls.capabilities and isinstance(its, (int, np.integer)) and its > 0:
        per_it = solve_any / int(its)
    return {"prepare": prep, "solve_rigid": solve_rigid, "solve_any": solve_any, "per_it": per_it,
            "first": first}


def bench_libigl(mesh: ig.Mesh, handles: ig.Handles, rigid: np.ndarray, arbitrary: np.ndarray,
                 repeat: int, iterations: int) -> dict[str, dict]:
    V, F = mesh.V, mesh.F
    b = handles.indices
    out: dict[str, dict] = {}

    def arap_pre() -> igl.ARAPData:
        data = igl.ARAPData()
        data.energy = igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS
        data.max_iter = iterations
        igl.arap_precomputation(V, F, 3, b.astype(np.int32), data)
        return data

    data = arap_pre()
    igl.arap_solve(rigid, data, V.copy())
    pre = timed(arap_pre, max(1, min(repeat, 3)))  # as bench_deformer times prepare
    sol = timed(lambda: igl.arap_solve(arbitrary, data, V.copy()), repeat)  # as it times solve
    out["arap"] = {"prepare": pre, "solve_rigid": sol, "solve_any": sol, "per_it": sol / max(iterations, 1)}

    L = igl.cotmatrix(V, F)
    M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
    Q = sp.csc_matrix(L @ sp.diags(1.0 / M.diagonal()) @ L)

    def mq_pre() -> object:
        d = igl.min_quad_with_fixed_data()
        igl.min_quad_with_fixed_precompute(Q, b.astype(np.int64), sp.csc_matrix((0, len(V))), True, d)
        return d

    try:
        d = mq_pre()
    except RuntimeError as exc:  # libigl's LLT fails on some meshes (e.g. near-degenerate triangles)
        print(f"note: libigl min_quad_with_fixed_precompute failed at {len(V)} vertices: {exc}")
        none = {"prepare": None, "solve_rigid": None, "solve_any": None}
        out["biharmonic"] = none
        out["harmonic"] = none
        return out
    zeros = np.zeros((len(V), 3))
    empty = np.zeros((0, 3))
    igl.min_quad_with_fixed_solve(d, zeros, rigid, empty)
    pre = timed(mq_pre, max(1, min(repeat, 3)))
    s_r = timed(lambda: igl.min_quad_with_fixed_solve(d, zeros, rigid, empty), repeat)
    s_a = timed(lambda: igl.min_quad_with_fixed_solve(d, zeros, arbitrary, empty), repeat)
    out["biharmonic"] = {"prepare": pre, "solve_rigid": s_r, "solve_any": s_a}
    h = timed(lambda: igl.harmonic(V, F, b.astype(np.int64), arbitrary, 2), max(1, min(repeat, 2)))
    out["harmonic"] = {"prepare": None, "solve_rigid": h, "solve_any": h}
    return out


def factorisation_floor(mesh: ig.Mesh, handles: ig.Handles, repeat: int) -> float | None:
    """Seconds of the one sparse Cholesky factorisation inside the biharmonic ``prepare`` alone:
    the reduced operator (the free rows and columns of ``L M^-1 L``) handed to ``CholeskyFactor``."""
    from igl_face.deform.laplacian import cotangent_operators, kharmonic_operator
    from igl_face.deform.quadratic import CholeskyFactor

    L, m = cotangent_operators(mesh)
    Q = kharmonic_operator(L, m, 2)
    free = np.setdiff1d(np.arange(mesh.n_vertices), handles.indices)
    reduced = sp.csc_matrix(sp.csr_matrix(Q / Q.diagonal().mean())[free][:, free])
    try:
        return timed(lambda: CholeskyFactor(reduced), max(1, min(repeat, 3)))
    except ig.IglFaceError:  # not positive definite on this mesh (the biharmonic row is skipped too)
        return None


def bench_face_ik(repeat: int) -> dict:
    if "face-ik" not in registry.names("deformer"):
        return {"skip": "no face-ik deformer registered"}
    if not os.environ.get("IGL_FACE_DATA"):
        return {"skip": "IGL_FACE_DATA is not set: the Surrey Face Model is needed"}
    try:
        model = ig.load_model("sfm")
        mesh = model.mesh()
    except ig.IglFaceError as exc:
        return {"skip": f"the Surrey Face Model could not be loaded: {exc}"}
    lm = np.asarray(model.landmark_vertices)
    idx = np.unique(lm[lm >= 0])
    idx = idx[np.linspace(0, len(idx) - 1, 10).astype(int)]
    T = mesh.V[idx] + np.random.default_rng(1).normal(scale=2.0, size=(10, 3))
    h = ig.Handles.from_vertices(idx, T)
    deformer = registry.create("deformer", "face-ik")
    t = time.perf_counter()
    prepared = deformer.prepare(mesh, h)
    prepared.solve(T)
    first = time.perf_counter() - t
    prep = timed(lambda: deformer.prepare(mesh, h), repeat)
    sol = timed(lambda: prepared.solve(T), max(repeat, 50))
    return {"prepare": prep, "solve_rigid": sol, "solve_any": sol, "first": first, "n": mesh.n_vertices}


def fmt(x: float | None, unit: str = "s") -> str:
    if x is None:
        return "—"
    if unit == "x":
        return f"{x:.2f}x"
    return f"{x * 1e3:.1f} ms" if x < 1 else f"{x:.2f} s"


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def _reach(r: tuple[int, float] | None) -> str:
    return "not reached" if r is None else f"{fmt(r[1])} ({r[0]} it)"


def convergence_table(args: argparse.Namespace, V0: np.ndarray, F0: np.ndarray) -> None:
    """Print the ARAP convergence table and the warm-started drags (see arap_convergence.py)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import arap_convergence as ac

    cases: list[tuple[str, ig.Mesh]] = []
    names = [c for c in args.cases.split(",") if c]
    data = os.environ.get("IGL_FACE_DATA")
    for c in names:
        if c in ("bust", "face"):
            if not data:
                print(f"skipped: {c} (IGL_FACE_DATA is not set)")
                continue
            f = {"bust": "decimated-max.obj", "face": "face.obj"}[c]
            cases.append((c, ig.load_mesh(Path(data) / "meshes" / f)))
        elif c == "bunny":
            cases.append((c, mesh_of_size(V0, F0, args.bunny_size)))
    print("## ARAP convergence: bottom 5% fixed, top 5% turned 40 degrees and moved 20% of the diagonal\n")
    reps = f"least of {args.repeat} runs" if args.stat == "min" else "one run"
    print(f"time ({reps}) and iterations from a prepared solver to an energy within 1e-3 / 1e-5 of the "
          f"converged energy; at most {args.max_iterations} iterations or {args.budget:g} s; ratio: our time "
          "over libigl's to the same energy (below 1 is faster)\n")
    print("| case | vertices | method | to 1e-3 | to 1e-5 | best gap | 1e-3 / libigl | 1e-5 / libigl "
          "| to libigl's best energy, / libigl's time |")
    print("|" + "---|" * 9)
    for name, mesh in [] if args.warm_only else cases:
        rows = ac.convergence_rows(name, mesh, args.max_iterations, args.budget, args.max_iterations,
                                   args.repeat if args.stat == "min" else 1)
        lib = rows[0]
        for r in rows:
            ratios = []
            for lv in ac.LEVELS:
                ours, base = r["reach"][lv], lib["reach"][lv]
                if r is lib or ours is None:
                    ratios.append("—")
                elif base is None:
                    ratios.append(f"< {ours[1] / lib['times'][-1]:.3f}x (libigl not there in "
                                  f"{fmt(lib['times'][-1])})")
                else:
                    ratios.append(f"{ours[1] / base[1]:.3f}x")
            lb = r["to_libigl_best"]
            lib_t = lib["to_libigl_best"][1] if lib["to_libigl_best"] else float("nan")
            best = "—" if r is lib or lb is None else f"{_reach(lb)}, {lb[1] / lib_t:.3f}x"
            print(f"| {name} | {r['n']} | {r['method']} | {_reach(r['reach'][1e-3])} | "
                  f"{_reach(r['reach'][1e-5])} | {r['best_gap']:.1e} | {ratios[0]} | {ratios[1]} | {best} |")
        sys.stdout.flush()
    if args.warm_steps > 0:
        print("\n## Warm-started drags (an editor's sequence, one prepared solver per setting): after "
              "the large drag, each step turns the top 2 degrees further and moves it 1% of the "
              "diagonal, from the solver's previous result\n")
        print("| case | step | method | start | gap after 1 iteration | to 1e-3 | to 1e-5 |")
        print("|" + "---|" * 7)
        for name, mesh in cases:
            for r in ac.warm_drag_rows(name, mesh, args.warm_steps, args.max_iterations):
                print(f"| {name} | {r['step']} | {r['method']} | {r['start']} | {r['first_gap']:.1e} "
                      f"| {_reach(r['reach'][1e-3])} | {_reach(r['reach'][1e-5])} |")
            sys.stdout.flush()
    print()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3500,28000,112000", help="vertex counts, comma-separated")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per measurement (median)")
    ap.add_argument("--iterations", type=int, default=10, help="ARAP iterations (ours and libigl's)")
    ap.add_argument("--deformers", default="", help="only these deformers (comma-separated)")
    ap.add_argument("--stat", choices=("median", "min"), default="median",
                    help="summary of the timed runs (min is steadier on a busy machine)")
    ap.add_argument("--table", choices=("speed", "convergence", "all"), default="all",
                    help="the speed table, the ARAP convergence table, or both")
    ap.add_argument("--cases", default="bust,face,bunny", help="convergence cases (comma-separated)")
    ap.add_argument("--bunny-size", type=int, default=112000, help="vertices of the convergence bunny")
    ap.add_argument("--budget", type=float, default=60.0,
                    help="seconds at most per method and case in the convergence table")
    ap.add_argument("--max-iterations", type=int, default=3000, help="iterations at most, convergence table")
    ap.add_argument("--warm-steps", type=int, default=3, help="warm-started drag steps per case")
    ap.add_argument("--warm-only", action="store_true", help="convergence table: only the warm-started drags")
    ap.add_argument("--arap-acceleration", choices=("none", "lbfgs", "anderson"), default="none",
                    help="ARAP's setting in the speed table (none: one plain iteration, libigl's work)")
    args = ap.parse_args(argv)
    global STAT, ARAP_ACCELERATION
    STAT = statistics.median if args.stat == "median" else min
    ARAP_ACCELERATION = args.arap_acceleration
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    names = registry.names("deformer")
    if args.deformers:
        names = [n for n in names if n in args.deformers.split(",")]
    for f in registry.failures():
        print(f"note: {f.kind} plugin {f.name} failed to load: {f.error}")
    import platform

    print(f"# Deformation benchmark ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"libigl {getattr(igl, '__version__', '2.6')}, {args.stat} of {args.repeat}, "
          f"ARAP iterations {args.iterations}, acceleration={args.arap_acceleration})\n")
    V0, F0 = bunny()
    if args.table in ("convergence", "all"):
        convergence_table(args, V0, F0)
    if args.table == "convergence":
        return 0
    header = ("| vertices | method | prepare | solve, rigid groups | solve, arbitrary targets | "
              "per iteration | first call | prepare / libigl | solve speed-up vs libigl |")
    print(header)
    print("|" + "---|" * 9)
    skipped: list[str] = []
    for size in sizes:
        mesh = mesh_of_size(V0, F0, size)
        handles, rigid, arbitrary = handle_setup(mesh)
        n = mesh.n_vertices
        base = bench_libigl(mesh, handles, rigid, arbitrary, args.repeat, args.iterations)
        for name in names:
            r = bench_deformer(name, mesh, handles, rigid, arbitrary, args.repeat, args.iterations)
            if "skip" in r:
                skipped.append(f"{name} at {n}: {r['skip']}")
                continue
            ref = base.get(BASELINES[name]) if name in BASELINES else None
            if ref is None:
                pref = base.get(PREPARE_BASELINES[name]) if name in PREPARE_BASELINES else None
                prep_txt = "—" if pref is None else fmt(ratio(r["prepare"], pref["prepare"]), "x")
                speed_txt = "— (no libigl counterpart)"
            elif name == "arap":
                prep_txt = fmt(ratio(r["prepare"], ref["prepare"]), "x")
                speed_txt = f"{fmt(ratio(ref['per_it'], r['per_it']), 'x')} per iteration"
            else:
                prep_txt = fmt(ratio(r["prepare"], ref["prepare"]), "x")
                speed = ratio(ref["solve_any"], r["solve_any"])
                sr = ratio(ref["solve_rigid"], r["solve_rigid"])
                speed_txt = f"{fmt(sr, 'x')} rigid, {fmt(speed, 'x')} arbitrary"
            print(f"| {n} | {name} | {fmt(r['prepare'])} | {fmt(r['solve_rigid'])} | {fmt(r['solve_any'])} | "
                  f"{fmt(r['per_it'])} | {fmt(r['first'])} | {prep_txt} | {speed_txt} |")
        b = base["arap"]
        print(f"| {n} | libigl arap_precomputation / arap_solve | {fmt(b['prepare'])} "
              f"| {fmt(b['solve_rigid'])} | {fmt(b['solve_any'])} | {fmt(b['per_it'])} | — | 1 | 1 |")
        b = base["biharmonic"]
        print(f"| {n} | libigl min_quad_with_fixed, biharmonic | {fmt(b['prepare'])} "
              f"| {fmt(b['solve_rigid'])} | {fmt(b['solve_any'])} | — | — | 1 | 1 |")
        b = base["harmonic"]
        print(f"| {n} | libigl harmonic k=2 (one-shot) | — | {fmt(b['solve_rigid'])} | {fmt(b['solve_any'])} "
              f"| — | — | — | — |")
        if "biharmonic" in names:
            f = factorisation_floor(mesh, handles, args.repeat)
            if f is not None:
                print(f"| {n} | biharmonic's factorisation alone (cholespy: ordering, simplicial LL^T, "
                      f"solve set-up) | {fmt(f)} | — | — | — | — | "
                      f"{fmt(ratio(f, base['biharmonic']['prepare']), 'x')} | — |")
        sys.stdout.flush()
    if "face-ik" in names:
        r = bench_face_ik(args.repeat)
        if "skip" in r:
            skipped.append(f"face-ik on the Surrey Face Model: {r['skip']}")
        else:
            print(f"| {r['n']} (SFM) | face-ik, 10 handles | {fmt(r['prepare'])} | {fmt(r['solve_rigid'])} "
                  f"| {fmt(r['solve_any'])} | — | {fmt(r['first'])} | — | — |")
    for s in skipped:
        print(f"\nskipped: {s}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
