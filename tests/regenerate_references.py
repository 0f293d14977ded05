"""Regenerate the stored reference results of every built-in deformer on every sample case.

Run on purpose, after a change to a deformer that is meant to change its results::

    IGL_FACE_DATA=/work/shared/data python tests/regenerate_references.py            # everything
    IGL_FACE_DATA=... python tests/regenerate_references.py --case knight --method arap  # one pair

and commit ``tests/references/``. ``tests/test_regression.py`` fails on any result that no longer
matches its reference (by more than ``TOL`` times the bounding-box diagonal), so a change in a
result is never silent.

Cases (``CASES``):

- ``bar``, ``plane``, ``sphere``, ``bumpy``: the project's sample meshes with their handle files
  (``meshes/``, described in ``igl_face/samples.py``);
- ``toy-face``: a small analytic morphable model (below), its mean face with four vertex handles and
  one surface-point handle dragged, the case on which Face IK applies without the shared data;
- ``knight``, ``bust``: the libigl tutorial set-ups 405 and 401 (``igl_face.deform.compare.libigl_setup``);
- ``sfm-smile``: the Surrey Face Model mean face with the ten-landmark smile
  (``igl_face.deform.compare.model_face_setup``).

References are one file per (case, method) under ``tests/references/CASE/``: for the project's own
cases the full result, ``METHOD.npz``; for the shared-data cases (whose data must never enter the
repository) a digest, ``METHOD.json``: the result's bounding box and mean, 64 seeded vertices, a
sketch (16 seeded Gaussian projections of all vertices, which any broad change moves), and, for
information, the SHA-256 of the result rounded to 1e-6 of the diagonal. A digest catches a change
of the sampled vertices, of the box or mean, or of many vertices at once; a change of one
unsampled vertex is caught once it exceeds about ``sqrt(n) TOL``. A method that cannot apply to a
case has a ``METHOD.json`` with ``"status": "skipped"`` and the reason. Only built-in methods
(``igl_face_plugins``) get references.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
REFERENCES = HERE / "references"
TOL = 1e-7
"""Largest allowed deviation of a vertex from its reference, relative to the bounding-box diagonal."""
N_SUBSET = 64
N_SKETCH = 16

sys.path.insert(0, str(ROOT))

from igl_face import DeformError, HandleError, Handles, Mesh, load_mesh, registry  # noqa: E402


# ---- cases ----------------------------------------------------------------------------------
def toy_face_model() -> Any:
    """An analytic morphable model on an 11 x 11 grid: 6 identity modes, 3 bounded blendshapes."""
    from igl_face.fitting.model import MorphableModel

    s = 11
    u, v = np.meshgrid(np.linspace(-1, 1, s), np.linspace(-1, 1, s), indexing="ij")
    u, v = u.ravel(), v.ravel()
    mean = np.c_[60 * u, 80 * v, 30 * np.cos(1.2 * u) * np.cos(0.9 * v)]
    idx = np.arange(s * s).reshape(s, s)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]

    def field(fx: np.ndarray, fy: np.ndarray, fz: np.ndarray) -> np.ndarray:
        return np.c_[fx, fy, fz].ravel()

    ident = np.stack([
        field(8 * u, 0 * u, 0 * u), field(0 * u, 10 * v, 0 * u), field(0 * u, 0 * u, 6 * np.cos(2 * u)),
        field(3 * u * v, 0 * u, 3 * v), field(0 * u, 4 * np.sin(2 * u), 0 * u),
        field(0 * u, 0 * u, 5 * np.exp(-4 * (u**2 + v**2))),
    ], axis=1)
    expr = np.stack([
        field(0 * u, 6 * np.exp(-6 * ((u - 0.3) ** 2 + (v + 0.4) ** 2)), 0 * u),
        field(0 * u, 6 * np.exp(-6 * ((u + 0.3) ** 2 + (v + 0.4) ** 2)), 0 * u),
        field(0 * u, 0 * u, 8 * np.exp(-8 * (v - 0.4) ** 2)),
    ], axis=1)
    return MorphableModel(
        mean=mean, identity_basis=ident, identity_std=np.ones(6), expression_basis=expr,
        expression_kind="blendshapes", faces=F, landmark_vertices=np.full(68, -1),
        contour_right=np.zeros(0, np.int64), contour_left=np.zeros(0, np.int64), name="toy-face",
    )


def toy_face_case() -> tuple[Mesh, Handles]:
    model = toy_face_model()
    mesh = model.mesh()
    verts = np.array([0, 10, 110, 120])
    vh = Handles.at_rest(mesh.V, verts)
    sh = Handles.from_surface_points(mesh.F, [96], [[0.2, 0.5, 0.3]], np.zeros((1, 3)))
    vertices = np.r_[vh.vertex_ids, sh.vertex_ids]
    bary = np.r_[vh.bary, sh.bary]
    rest = Handles(vertices, bary, np.zeros((5, 3))).points(mesh.V)
    moves = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [4.0, 5.0, 3.0]])
    return mesh, Handles(vertices, bary, rest + moves, groups=[0, 0, 0, 0, 1])


def sample_case(name: str) -> Callable[[], tuple[Mesh, Handles]]:
    def load() -> tuple[Mesh, Handles]:
        mesh = load_mesh(ROOT / "meshes" / f"{name}.obj")
        return mesh, Handles.load(ROOT / "meshes" / f"{name}-handles.json", mesh.V, mesh.F)

    return load


def shared_case(name: str) -> Callable[[], tuple[Mesh, Handles]]:
    def load() -> tuple[Mesh, Handles]:
        from igl_face.deform.compare import libigl_setup, model_face_setup

        return model_face_setup("sfm") if name == "sfm-smile" else libigl_setup(name)

    return load


CASES: dict[str, tuple[Callable[[], tuple[Mesh, Handles]], str | None]] = {
    # name: (loader, shared-data file it needs, or None for the project's own cases)
    "bar": (sample_case("bar"), None),
    "plane": (sample_case("plane"), None),
    "sphere": (sample_case("sphere"), None),
    "bumpy": (sample_case("bumpy"), None),
    "toy-face": (toy_face_case, None),
    "knight": (shared_case("knight"), "meshes/decimated-knight.off"),
    "bust": (shared_case("bust"), "meshes/decimated-max.obj"),
    "sfm-smile": (shared_case("sfm-smile"), "sfm/sfm_shape_3448.bin"),
}


def builtin_methods() -> list[str]:
    """The registered deformers that ship with igl-face."""
    return [n for n in registry.names("deformer")
            if registry.get("deformer", n).__module__.startswith("igl_face_plugins.")]


# ---- results and digests --------------------------------------------------------------------
def run(method: str, mesh: Mesh, handles: Handles) -> tuple[np.ndarray | None, str]:
    """``(V, "")`` for a method with default parameters, or ``(None, reason)`` when it cannot apply."""
    from igl_face.deform.compare import cannot_apply

    cls = registry.get("deformer", method)
    reason = cannot_apply(cls.capabilities, mesh, handles)
    if reason:
        return None, reason
    try:
        prepared = registry.create("deformer", method).prepare(mesh, handles)
    except (DeformError, HandleError) as exc:
        return None, str(exc)
    return np.asarray(prepared.solve(handles.targets), np.float64), ""


def digest(V: np.ndarray, V0: np.ndarray) -> dict[str, Any]:
    """A compact fingerprint of a result ``V (n,3)`` of rest mesh ``V0 (n,3)``."""
    n = len(V)
    diag = float(np.linalg.norm(V0.max(axis=0) - V0.min(axis=0)))
    rng = np.random.default_rng(20240601)
    R = rng.standard_normal((N_SKETCH, n)) / np.sqrt(n)
    subset = np.sort(rng.choice(n, min(N_SUBSET, n), replace=False))
    q = np.round((V - V0.min(axis=0)) / diag * 1e6).astype(np.int64)
    D = np.linalg.norm(V - V0, axis=1)
    return {
        "n_vertices": n,
        "bbox_diagonal": diag,
        "sketch": (R @ V).tolist(),
        "sketch_norms": np.linalg.norm(R, axis=1).tolist(),
        "subset": subset.tolist(),
        "subset_positions": V[subset].tolist(),
        "mean": V.mean(axis=0).tolist(),
        "min": V.min(axis=0).tolist(),
        "max": V.max(axis=0).tolist(),
        "max_displacement": float(D.max()),
        "sha256_rounded": hashlib.sha256(q.tobytes()).hexdigest(),
    }


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A compressed ``.npz`` with fixed timestamps, so that equal results give equal files."""
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, a in arrays.items():
            arr = io.BytesIO()
            np.lib.format.write_array(arr, np.asarray(a), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, arr.getvalue())
    return buf.getvalue()


def reference_path(case: str, method: str, full: bool) -> Path:
    return REFERENCES / case / f"{method}.{'npz' if full else 'json'}"


def write_reference(case: str, method: str) -> Path:
    """Compute and store the reference of ``method`` on ``case``; returns the file written."""
    from igl_face.files import atomic_path, write_text

    loader, shared = CASES[case]
    mesh, handles = loader()
    V, reason = run(method, mesh, handles)
    full = shared is None and V is not None
    path = reference_path(case, method, full)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in (reference_path(case, method, True), reference_path(case, method, False)):
        if stale != path and stale.exists():
            stale.unlink()
    meta = {"case": case, "method": method, "params": registry.describe("deformer", method)["params"]}
    if V is None:
        write_text(path, json.dumps({**meta, "status": "skipped", "reason": reason}, indent=1) + "\n")
    elif full:
        data = npz_bytes({"V": V, "meta": np.array(json.dumps({**meta, "status": "ok"}))})
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    else:
        write_text(path, json.dumps({**meta, "status": "ok", **digest(V, mesh.V)}, indent=1) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", action="append", choices=sorted(CASES), help="only these cases")
    ap.add_argument("--method", action="append", help="only these methods")
    args = ap.parse_args(argv)
    from igl_face.data import find

    methods = args.method or builtin_methods()
    for case in args.case or list(CASES):
        needs = CASES[case][1]
        if needs and find(needs) is None:
            print(f"error: case {case!r} needs {needs} under IGL_FACE_DATA", file=sys.stderr)
            return 2
        for method in methods:
            path = write_reference(case, method)
            print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
