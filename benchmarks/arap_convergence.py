"""ARAP convergence: time and iterations from a prepared solver to a converged shape, against libigl.

Imported by ``benchmarks/deform.py`` (its convergence table, ``--table convergence``). Each case is
a mesh with a large drag: the lowest 5% of the vertices (by y) fixed, the highest 5% turned by 40
degrees about z and moved by 20% of the bounding-box diagonal along x. For libigl's
``arap_solve`` (spokes-and-rims, its single-precision rotations) and for each setting of our
``arap`` deformer, the table gives the time and the iterations from a prepared solver (the
starting point is libigl's: the rest mesh with the handle targets written in) until the energy
is within 1e-3 and within 1e-5 (relative) of the converged energy. Energies are all evaluated
the same way (double precision, best rotations, spokes-and-rims).

The converged energy of a case is the lowest energy any setting reaches: found once by a long
L-BFGS run and cached in ``benchmarks/.arap-converged.json`` (git-ignored), keyed by a digest of
the mesh and targets; a run of the table that goes lower still updates it.

libigl is run one iteration per call, each call starting from the previous result (the same
iterations as one call with ``max_iter`` iterations); only the calls are timed. Ours run in one
``solve`` each; their reported times (``info["times"]``) include computing the energy every
iteration, which the stopping rule needs. Runs stop at ``max_iterations`` or ``budget`` seconds
(ours: at the iterations that fit in the budget at the speed of a 5-iteration probe).
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import igl
import numpy as np

import igl_face as ig
from igl_face.registry import registry

CACHE = Path(__file__).resolve().parent / ".arap-converged.json"
LEVELS = (1e-3, 1e-5)
LONG_TOLERANCE = 1e-12
"""The long runs behind the converged energy stop when an iteration gains less than this (relative)."""
SETTINGS = {
    "none": {"acceleration": "none"},
    "anderson": {"acceleration": "anderson"},
    "lbfgs": {"acceleration": "lbfgs"},
    "lbfgs, coarse=0.06": {"acceleration": "lbfgs", "coarse": 0.06},
}


def large_drag(mesh: ig.Mesh, turn_degrees: float = 40.0, move: float = 0.2) -> tuple[ig.Handles, np.ndarray]:
    """Bottom 5% of the vertices (by y) fixed; top 5% turned about z and moved along x."""
    V = mesh.V
    n = len(V)
    order = np.argsort(V[:, 1], kind="stable")
    k = max(1, n // 20)
    fixed, moved = order[:k], order[-k:]
    b = np.concatenate([fixed, moved])
    th = np.radians(turn_degrees)
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    c = V[moved].mean(axis=0)
    T = V[b].copy()
    T[k:] = (V[moved] - c) @ R.T + c + np.array([move, 0.0, 0.0]) * mesh.bbox_diagonal
    return ig.Handles.from_vertices(b, T), T


def _key(mesh: ig.Mesh, T: np.ndarray, U0: np.ndarray | None) -> str:
    h = hashlib.sha256()
    for a in (mesh.V, mesh.F, T) + (() if U0 is None else (U0,)):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


def _load_cache() -> dict:
    try:
        return json.loads(CACHE.read_text())
    except (OSError, ValueError):
        return {}


def _store(key: str, energy: float) -> None:
    cache = _load_cache()
    if key not in cache or energy < cache[key]:
        cache[key] = energy
        CACHE.write_text(json.dumps(cache, indent=1, sort_keys=True))


def _ours(mesh: ig.Mesh, handles: ig.Handles, setting: dict, iterations: int,
          initial: np.ndarray | None = None, energy_tolerance: float | None = None
          ) -> tuple[list[float], list[float], float, np.ndarray]:
    d = registry.create("deformer", "arap", iterations=iterations, energy_tolerance=energy_tolerance,
                        **setting)
    p = d.prepare(mesh, handles)
    U = p.solve(handles.targets, initial=initial)
    info = p.info
    return info["energies"], info["times"], info["initial_energy"], U


def converged_energy(mesh: ig.Mesh, handles: ig.Handles, iterations: int,
                     initial: np.ndarray | None = None) -> float:
    """The cached converged energy, or the lowest of long accelerated runs (then cached)."""
    key = _key(mesh, handles.targets, initial)
    cache = _load_cache()
    if key in cache:
        return float(cache[key])
    energies = _ours(mesh, handles, SETTINGS["lbfgs"], iterations, initial, LONG_TOLERANCE)[0]
    best = min(energies, default=np.inf)
    _store(key, best)
    return best


def libigl_trace(mesh: ig.Mesh, handles: ig.Handles, evaluate: object, max_iterations: int,
                 budget: float, stop: float) -> tuple[list[float], list[float]]:
    """libigl's energies and cumulative solve times per iteration (until ``stop`` or the budget)."""
    b = handles.indices.astype(np.int32)
    data = igl.ARAPData()
    data.energy = igl.ARAP_ENERGY_TYPE_SPOKES_AND_RIMS
    data.max_iter = 1
    igl.arap_precomputation(mesh.V, mesh.F, 3, b, data)
    T = handles.targets
    U = mesh.V.copy()
    U[handles.indices] = T
    energies, times = [], []
    total = 0.0
    for _ in range(max_iterations):
        t = time.perf_counter()
        U = igl.arap_solve(T, data, U)
        total += time.perf_counter() - t
        energies.append(evaluate(U))
        times.append(total)
        if energies[-1] <= stop or total > budget:
            break
    return energies, times


def first_reach(energies: list[float], times: list[float], target: float) -> tuple[int, float] | None:
    """(iterations, seconds) at the first energy <= ``target``, or None."""
    for i, e in enumerate(energies):
        if e <= target:
            return i + 1, times[i]
    return None


def _fastest(runs: list[tuple[list[float], list[float]]]) -> tuple[list[float], list[float]]:
    """The energies of deterministic repeated runs and, per iteration, the least time to it."""
    k = min(len(e) for e, _ in runs)
    return runs[0][0][:k], [min(t[i] for _, t in runs) for i in range(k)]


def convergence_rows(name: str, mesh: ig.Mesh, max_iterations: int, budget: float,
                     long_iterations: int, repeat: int = 1) -> list[dict]:
    """One row per method for one case: time and iterations to each of ``LEVELS`` (with
    ``repeat`` runs of each, the least time to each iteration: ``--stat min``)."""
    handles, T = large_drag(mesh)
    e_star = converged_energy(mesh, handles, long_iterations)
    rows = []
    probe = registry.create("deformer", "arap", acceleration="none").prepare(mesh, handles)
    P = np.empty((probe._scatter.n_rotations, 3, 3))

    def evaluate(U: np.ndarray) -> float:
        return probe._evaluate(np.ascontiguousarray(U[probe._perm], dtype=np.float64), P, T)  # its order

    lowest = e_star
    e_lib, t_lib = _fastest([libigl_trace(mesh, handles, evaluate, max_iterations, budget,
                                          e_star * (1 + min(LEVELS))) for _ in range(repeat)])
    rows.append({"case": name, "n": mesh.n_vertices, "method": "libigl arap_solve",
                 "energies": e_lib, "times": t_lib})
    for label, setting in SETTINGS.items():
        if "coarse" in setting and mesh.n_vertices < 50_000:
            continue  # the coarse start is measured on the big mesh (a 6% bust has 300 vertices)
        e, t, _, _ = _ours(mesh, handles, setting, 5)  # per-iteration time, to hold the budget
        its = max(5, min(max_iterations, int(budget * len(t) / t[-1])))
        e, t = _fastest([_ours(mesh, handles, setting, its)[:2] for _ in range(repeat)])
        rows.append({"case": name, "n": mesh.n_vertices, "method": f"arap acceleration={label}",
                     "energies": e, "times": t})
        lowest = min(lowest, min(e))
    if lowest < e_star:
        _store(_key(mesh, T, None), lowest)
        e_star = lowest
    e_lib_best = min(e_lib)
    for r in rows:
        r["e_star"] = e_star
        r["to_libigl_best"] = first_reach(r["energies"], r["times"], e_lib_best)
        r["reach"] = {lv: first_reach(r["energies"], r["times"], e_star * (1 + lv)) for lv in LEVELS}
        r["best_gap"] = (min(r["energies"]) - e_star) / abs(e_star)
    return rows


def warm_drag_rows(name: str, mesh: ig.Mesh, steps: int, long_iterations: int,
                   iterations: int = 50) -> list[dict]:
    """An editor's drag: one prepared solver per setting, as an editor keeps it, first solves the
    large drag from the rest mesh, then each step turns the top 2 degrees further and moves
    it 1% of the diagonal, starting from that solver's previous result (``solve(T,
    initial=U_prev)`` with the default stopping rule; the plain iteration at most ``iterations``);
    iterations and time to 1e-3 / 1e-5 of each step's converged energy (a long L-BFGS run from
    the converged previous step, cached; or lower, if the setting goes lower)."""
    rows = []
    handles, T0 = large_drag(mesh)
    U_ref = _ours(mesh, handles, SETTINGS["lbfgs"], long_iterations, None, LONG_TOLERANCE)[3]
    solvers = {label: registry.create("deformer", "arap", **SETTINGS[label],
                                      **({"iterations": iterations} if label == "none" else {})
                                      ).prepare(mesh, handles) for label in ("anderson", "lbfgs", "none")}
    # as an editor: the large drag solved from the rest mesh (the plain iteration, capped, would
    # not get there: it starts from the converged shape)
    prev = {label: p.solve(T0, initial=U_ref if label == "none" else None) for label, p in solvers.items()}
    for s in range(1, steps + 1):
        h, T = large_drag(mesh, 40.0 + 2.0 * s, 0.2 + 0.01 * s)
        e_star = converged_energy(mesh, h, long_iterations, U_ref)
        for label, p in solvers.items():
            prev[label] = p.solve(T, initial=prev[label])
            e, t = p.info["energies"], p.info["times"]
            e_low = min(e_star, min(e))
            rows.append({"case": name, "step": s, "method": label, "start": p.info["start"],
                         "reach": {lv: first_reach(e, t, e_low * (1 + lv)) for lv in LEVELS},
                         "first_gap": (e[0] - e_low) / abs(e_low)})
        U_ref = _ours(mesh, h, SETTINGS["lbfgs"], long_iterations, U_ref, LONG_TOLERANCE)[3]
    return rows
