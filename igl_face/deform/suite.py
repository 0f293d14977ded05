"""A suite of comparison cases run as one job: one summary, and the regression run of a collection.

A suite is a TOML file; paths in it are relative to the file::

    methods = ["arap", "arap@iterations=50", "laplacian", "biharmonic"]   # default of every case
    references = "references"      # folder of CASE.json references (--check, --write-references)
    rank_by = "angle"              # the verdict's criterion (compare.RANK_BY)

    [[case]]
    name = "bar"
    mesh = "meshes/bar.obj"        # a mesh file, libigl:knight, model:sfm, ...
    handles = "meshes/bar-handles.json"
    methods = ["arap", "biharmonic"]   # optional, else the suite's
    move = ["1=0,0.2,0"]               # optional, as compare --move

    [[folder]]                     # every MESH.{obj,off,ply,stl} with MESH-handles.json (or .dmat)
    path = "more-meshes"

``run_suite(suite, out_dir)`` runs every case (``compare`` then ``write_report`` into
``out_dir/CASE/``, and with ``check`` the case's reference) on an executor, by default a local
process pool (``concurrent.futures``; any ``Executor`` works, such as a Dask ``distributed``
client's ``get_executor()``, the batch engine), with a progress bar (tqdm when installed), and
writes ``summary.md``, ``summary.json`` and ``summary.png`` (one row per case: its ranked methods,
coloured by the chosen per-face distortion).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from igl_face.errors import IglFaceError

MESH_EXTENSIONS = (".obj", ".off", ".ply", ".stl")
SUMMARY_FILES = ("summary.md", "summary.json", "summary.png")


@dataclass(frozen=True)
class SuiteCase:
    """One case of a suite: a mesh spec and handle file as ``compare`` takes them, and methods."""

    name: str
    mesh: str
    handles: str | None = None
    methods: tuple[str, ...] = ()
    move: tuple[str, ...] = ()
    reference: str | None = None


@dataclass
class Suite:
    """The cases of a suite file, with its defaults."""

    path: Path
    cases: list[SuiteCase]
    rank_by: str = "angle"
    references: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def _toml(path: Path) -> dict[str, Any]:
    from igl_face.files import load_toml, read_input

    return load_toml(read_input(path, document=True), f"suite {os.fspath(path)!r}")


def _strings(v: Any, where: str) -> tuple[str, ...]:
    if v is None:
        return ()
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise IglFaceError(f"{where}: expected a list of strings, got {v!r}")
    return tuple(v)


def load_suite(path: str | os.PathLike[str]) -> Suite:
    """Read a suite file (see the module docstring); ``IglFaceError`` naming what is wrong."""
    p = Path(path)
    where = f"suite {os.fspath(path)!r}"
    doc = _toml(p)
    base = p.parent
    known = {"methods", "references", "rank_by", "case", "folder"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise IglFaceError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    default_methods = _strings(doc.get("methods"), f"{where}: methods")

    def spec(text: str) -> str:  # a mesh path relative to the suite, or libigl:/model: as is
        if ":" in text.split("/")[0] and not os.path.isabs(text):
            return text
        return os.fspath(base / text)

    cases: list[SuiteCase] = []
    for i, c in enumerate(doc.get("case", [])):
        w = f"{where}: case {i + 1}"
        if not isinstance(c, dict) or not isinstance(c.get("mesh"), str):
            raise IglFaceError(f'{w}: needs mesh = "..."')
        bad = sorted(set(c) - {"name", "mesh", "handles", "methods", "move", "reference"})
        if bad:
            raise IglFaceError(f"{w}: unknown key(s) {', '.join(bad)}")
        name = str(c.get("name") or Path(c["mesh"].split(":")[-1]).stem)
        handles = c.get("handles")
        if handles is not None and not isinstance(handles, str):
            raise IglFaceError(f"{w}: handles must be a file name")
        cases.append(
            SuiteCase(
                name,
                spec(c["mesh"]),
                os.fspath(base / handles) if handles else None,
                _strings(c.get("methods"), f"{w}: methods") or default_methods,
                _strings(c.get("move"), f"{w}: move"),
                os.fspath(base / c["reference"]) if c.get("reference") else None,
            )
        )
    for i, f in enumerate(doc.get("folder", [])):
        w = f"{where}: folder {i + 1}"
        if not isinstance(f, dict) or not isinstance(f.get("path"), str):
            raise IglFaceError(f'{w}: needs path = "..."')
        folder = base / f["path"]
        if not folder.is_dir():
            raise IglFaceError(f"{w}: {os.fspath(folder)!r} is not a folder")
        methods = _strings(f.get("methods"), f"{w}: methods") or default_methods
        found = 0
        for mesh in sorted(folder.iterdir()):
            if mesh.suffix.lower() not in MESH_EXTENSIONS:
                continue
            for ext in (".json", ".dmat"):
                h = mesh.with_name(f"{mesh.stem}-handles{ext}")
                if h.is_file():
                    cases.append(SuiteCase(mesh.stem, os.fspath(mesh), os.fspath(h), methods))
                    found += 1
                    break
        if not found:
            raise IglFaceError(
                f"{w}: no MESH file with a MESH-handles.json (or .dmat) beside it in {os.fspath(folder)!r}"
            )
    if not cases:
        raise IglFaceError(f"{where}: no [[case]] or [[folder]]")
    names = [c.name for c in cases]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise IglFaceError(f"{where}: case name(s) {', '.join(dup)} used twice; give each case a name")
    for c in cases:
        _check_case(c, where)
    refs = doc.get("references")
    rank_by = doc.get("rank_by", "angle")
    from igl_face.deform.compare import RANK_BY

    if rank_by not in RANK_BY:
        raise IglFaceError(f"{where}: rank_by {rank_by!r}: expected one of {', '.join(RANK_BY)}")
    return Suite(p, cases, rank_by, base / refs if isinstance(refs, str) else None)


def _check_case(case: SuiteCase, where: str) -> None:
    """Refuse, before any work, a case whose name is not a plain file name (it names the case's
    report folder and reference file: ``../x`` would write outside the output folder), whose mesh
    or handle file cannot be read, or whose moves are malformed."""
    from igl_face.cli.deform import parse_moves
    from igl_face.errors import HandleError, MeshError
    from igl_face.files import check_input_file

    w = f"{where}: case {case.name!r}"
    n = case.name
    if not n.strip() or n in (".", "..") or any(ch in n for ch in "/\\\0") or n.startswith("."):
        raise IglFaceError(f"{w}: a case name must be a plain file name (no '/', '\\', and not starting "
                           "with '.'); it names the case's report folder")
    if not case.mesh.startswith(("libigl:", "model:")):
        check_input_file(case.mesh, MeshError)
    if case.handles is not None:
        check_input_file(case.handles, HandleError)
    try:
        parse_moves(list(case.move))
    except HandleError as exc:
        raise HandleError(f"{w}: {exc}") from None


def check_suite_methods(suite: Suite) -> None:
    """Parse every case's methods (``PluginError`` before any work for a bad name or parameter)."""
    from igl_face.deform.compare import parse_method

    for c in suite.cases:
        for m in c.methods:
            parse_method(m)


def reference_of(suite: Suite, case: SuiteCase) -> Path:
    """The reference file of a case: its own ``reference``, else ``REFERENCES/NAME.json``."""
    if case.reference:
        return Path(case.reference)
    folder = suite.references or suite.path.parent / "references"
    return folder / f"{case.name}.json"


def run_case(
    case: SuiteCase, out_dir: str, mode: str, reference: str | None, rank_by: str, colour: str, max_faces: int
) -> dict[str, Any]:
    """Run one case (in a worker): compare, write its report, and check or write its reference.

    ``mode``: ``"report"``, ``"check"`` or ``"write"``. Returns a JSON-ready summary row; an
    error of the case is reported in the row (``"error"``), not raised, so one bad case does not
    stop the suite.
    """
    from igl_face.cli.deform import load_case
    from igl_face.deform.compare import compare, parse_method
    from igl_face.deform.reference import check_reference, write_reference
    from igl_face.deform.report import write_report

    t0 = time.perf_counter()
    row: dict[str, Any] = {"case": case.name, "mesh": case.mesh, "error": None, "deviations": []}
    try:
        mesh, handles, inputs, _ = load_case(case.mesh, case.handles, list(case.move))
        methods = [parse_method(m) for m in case.methods] or None
        if mode == "check":
            report, devs = check_reference(mesh, handles, reference, methods=methods, case=case.name)
            report.rank_by = rank_by
            row["deviations"] = [d.to_json() for d in devs]
        else:
            report = compare(mesh, handles, methods=methods, case=case.name, rank_by=rank_by)
            if mode == "write":
                write_reference(report, reference, inputs=inputs)
        write_report(report, Path(out_dir) / case.name, inputs=inputs, colour=colour, max_faces=max_faces)
        v = report.verdict()
        row.update(
            {
                "n_vertices": mesh.n_vertices,
                "n_faces": mesh.n_faces,
                "verdict": v,
                "metrics": {
                    n: {
                        k: r.metrics.get(k)
                        for k in ("angle_distortion", "arap_energy", "solve_seconds", "handle_error_relative")
                    }
                    for n, r in report.results.items()
                },
                "failed": report.all_failed,
                "skipped": report.skipped,
                "picture": _picture_rows(report, v["ranking"], colour),
            }
        )
    except Exception as exc:
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["seconds"] = time.perf_counter() - t0
    return row


def _picture_rows(report: Any, ranking: Sequence[str], colour: str) -> dict[str, Any]:
    """A small front view per ranked method, for the summary grid (decimated, values per face)."""
    import numpy as np

    from igl_face.deform import metrics
    from igl_face.deform.render import decimation, upright_cameras

    mesh = report.mesh
    dec = decimation(mesh.V, mesh.F, 1500)
    fn = metrics.FACE_MEASURES[colour][0]
    front, _ = upright_cameras(mesh.V, mesh.F)
    out = {"toward": front.toward.tolist(), "up": front.up.tolist(), "panels": []}
    for name in ["rest mesh", *ranking]:
        V = mesh.V if name == "rest mesh" else report.results[name].V
        fv = np.zeros(mesh.n_faces) if name == "rest mesh" else fn(mesh.V, V, mesh.F)
        if dec is None:
            Fd, Vd, fd = mesh.F, V, fv
        else:
            from igl_face.deform.render import _coarse, per_vertex

            Fd, mapping = dec
            nc = int(mapping.max()) + 1
            Vd = _coarse(V, mapping, nc)
            pv = per_vertex(fv, mesh.F, mesh.n_vertices)
            fd = _coarse(np.c_[pv, pv, pv], mapping, nc)[:, 0][Fd].mean(axis=1)
        out["panels"].append(
            {
                "name": name,
                "V": np.asarray(Vd, np.float32),
                "F": np.asarray(Fd, np.int32),
                "values": np.asarray(fd, np.float32),
            }
        )
    return out


def _progress(items: Iterable[Any], total: int, desc: str) -> Iterable[Any]:
    """tqdm over ``items`` when installed, else a plain ``desc: i/total`` line per item (stderr)."""
    try:
        from tqdm import tqdm
    except ModuleNotFoundError:

        def plain() -> Iterable[Any]:
            for i, x in enumerate(items, 1):
                print(f"{desc}: {i}/{total}", file=sys.stderr, flush=True)
                yield x

        return plain()
    return tqdm(items, total=total, desc=desc, unit="case")


def default_executor(n_cases: int) -> Executor:
    """A local process pool with up to ``os.cpu_count()`` workers (spawned: no inherited threads)."""
    import multiprocessing

    workers = max(1, min(n_cases, os.cpu_count() or 1))
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def run_suite(
    suite: Suite | str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    mode: str = "report",
    colour: str = "angle",
    max_faces: int = 8000,
    executor: Executor | Callable[[int], Executor] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run every case of ``suite`` and write the summary into ``out_dir``; returns the summary.

    ``mode``: ``"report"`` (reports only), ``"check"`` (each case against its reference: the
    regression run of the collection) or ``"write"`` (write the references). ``executor``: an
    ``Executor`` to submit the cases to (not shut down here), or a factory ``n_cases ->
    Executor``; default ``default_executor``.
    """
    s = suite if isinstance(suite, Suite) else load_suite(suite)
    if mode not in ("report", "check", "write"):
        raise IglFaceError(f"mode {mode!r}: expected report, check or write")
    check_suite_methods(s)
    refs = {c.name: reference_of(s, c) for c in s.cases}
    if mode == "check":
        missing = [os.fspath(p) for p in refs.values() if not p.is_file()]
        if missing:
            raise IglFaceError(
                f"--check: no reference {missing[0]!r}"
                + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
                + "; write them with --write-references"
            )
    if mode == "write":
        for p in refs.values():
            if not p.parent.is_dir():
                p.parent.mkdir(parents=True, exist_ok=True)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise IglFaceError(f"--out {os.fspath(out_dir)!r} is an existing file")
    out.mkdir(parents=True, exist_ok=True)
    own = executor is None or (callable(executor) and not isinstance(executor, Executor))
    ex = (
        default_executor(len(s.cases))
        if executor is None
        else executor
        if isinstance(executor, Executor)
        else executor(len(s.cases))
    )
    rows: dict[str, dict[str, Any]] = {}
    try:
        futures: dict[Future, str] = {
            ex.submit(
                run_case, c, os.fspath(out), mode, os.fspath(refs[c.name]), s.rank_by, colour, max_faces
            ): c.name
            for c in s.cases
        }
        done = as_completed(futures)
        for fut in _progress(done, len(futures), "compare-suite") if progress else done:
            rows[futures[fut]] = fut.result()
    finally:
        if own:
            ex.shutdown(wait=True, cancel_futures=True)
    ordered = [rows[c.name] for c in s.cases]
    from igl_face.deform.suite_summary import write_summary

    return write_summary(ordered, out, mode=mode, colour=colour, suite=s)
