"""Regression: every deformer's result on every sample case matches its stored reference.

The references live in ``tests/references/CASE/METHOD.{npz,json}``; they are rewritten only on
purpose, with ``IGL_FACE_DATA=/path/to/data python tests/regenerate_references.py`` (see its
docstring), after a change meant to alter results. A result that moved by more than ``TOL`` times
the bounding-box diagonal fails with its largest deviation; a method that used to apply and no
longer does (or the reverse) fails too. A registered third-party method without references is
skipped with the reason.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from conftest import data_path
from regenerate_references import (
    CASES,
    TOL,
    builtin_methods,
    digest,
    reference_path,
    run,
)

from igl_face import registry

REGENERATE = "IGL_FACE_DATA=/path/to/data python tests/regenerate_references.py"
PAIRS = [(c, m) for c in CASES for m in registry.names("deformer")]


@pytest.fixture(scope="module")
def loaded_cases():
    return {}


def _case(loaded_cases, case):
    loader, shared = CASES[case]
    if shared:
        data_path(shared)
    if case not in loaded_cases:
        loaded_cases[case] = loader()
    return loaded_cases[case]


def _reference(case, method):
    for full in (True, False):
        p = reference_path(case, method, full)
        if p.exists():
            if full:
                with np.load(io.BytesIO(p.read_bytes())) as z:
                    return {**json.loads(str(z["meta"])), "V": z["V"]}
            return json.loads(p.read_text())
    return None


@pytest.mark.parametrize("case,method", PAIRS, ids=[f"{c}-{m}" for c, m in PAIRS])
def test_result_matches_reference(case, method, loaded_cases):
    ref = _reference(case, method)
    if ref is None:
        if method not in builtin_methods():
            pytest.skip(f"no stored reference for third-party method {method!r} on case {case!r}")
        pytest.fail(f"no stored reference for built-in method {method!r} on case {case!r}; "
                    f"create it on purpose with `{REGENERATE} --case {case} --method {method}`")
    mesh, handles = _case(loaded_cases, case)
    V, reason = run(method, mesh, handles)
    if ref["status"] == "skipped":
        assert V is None, f"{method} now applies to {case} (it was skipped: {ref['reason']}); `{REGENERATE}`"
        return
    assert V is not None, f"{method} no longer applies to {case}: {reason}"
    dev, detail = deviation(ref, V, mesh.V)
    assert dev <= TOL, (f"{method} on {case} moved by up to {dev:.3g} x diagonal from its reference "
                        f"(tolerance {TOL}{detail}); if meant, regenerate with `{REGENERATE}`")


def deviation(ref, V, V0):
    """Largest deviation of ``V`` from a reference, relative to the diagonal, and a detail string."""
    diag = float(np.linalg.norm(V0.max(axis=0) - V0.min(axis=0)))
    if "V" in ref:
        return float(np.abs(V - ref["V"]).max()) / diag, ""
    now = digest(V, V0)
    if now["n_vertices"] != ref["n_vertices"]:
        return np.inf, f"; {now['n_vertices']} vertices, the reference has {ref['n_vertices']}"
    devs = {
        "sampled vertices": np.abs(np.array(now["subset_positions"]) - ref["subset_positions"]).max(),
        "box and mean": max(np.abs(np.array(now[k]) - ref[k]).max() for k in ("min", "max", "mean")),
        "projections": (np.abs(np.array(now["sketch"]) - ref["sketch"])
                        / np.array(ref["sketch_norms"])[:, None]).max(),
    }
    worst = max(devs, key=devs.get)
    return float(devs[worst]) / diag, f"; worst in the {worst}"


def test_a_changed_result_is_detected():
    mesh, handles = CASES["toy-face"][0]()
    V, _ = run("biharmonic", mesh, handles)
    ref_digest = digest(V, mesh.V)
    outside = next(i for i in range(len(V)) if i not in set(ref_digest["subset"]))
    W = V.copy()
    W[outside, 1] += 5 * TOL * mesh.bbox_diagonal
    assert deviation({"V": V}, W, mesh.V)[0] > TOL, "a full reference must catch any vertex"
    W = V.copy()
    W[ref_digest["subset"][0], 1] += 5 * TOL * mesh.bbox_diagonal
    assert deviation(ref_digest, W, mesh.V)[0] > TOL, "a change of a sampled vertex went unnoticed"
    W = V.copy()
    W[outside, 1] += 5 * np.sqrt(len(V)) * TOL * mesh.bbox_diagonal
    assert deviation(ref_digest, W, mesh.V)[0] > TOL, "a change of another vertex went unnoticed"
    rng = np.random.default_rng(0)
    W = V + 5 * TOL * mesh.bbox_diagonal * np.sin(V / 7.0 + rng.uniform(0, 6, 3))
    assert deviation(ref_digest, W, mesh.V)[0] > TOL, "a broad change went unnoticed"
    W = V + 0.01 * TOL * mesh.bbox_diagonal * rng.standard_normal(V.shape)
    assert deviation(ref_digest, W, mesh.V)[0] <= TOL, "rounding-level noise must pass"


def test_references_are_small():
    from regenerate_references import REFERENCES

    total = sum(p.stat().st_size for p in REFERENCES.rglob("*") if p.is_file())
    assert total < 2 * 1024 * 1024, f"tests/references holds {total / 1e6:.2f} MB"
