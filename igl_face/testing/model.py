"""Conformance checks for ``model`` (morphable model loader) plugins, run over every registered loader.

A loader is created with its default parameters and loaded; when that cannot load here (the model's
files are not installed) and the loader takes a ``path``, the checks write a small synthetic model in
igl-face's ``.npz`` format and try that; when neither loads, the checks that need a model are skipped
(``unittest.SkipTest``, which pytest honours) with the loader's own error as the reason. The checks:

- ``load`` returns a ``MorphableModel`` or raises ``ModelError``, never another exception;
- arrays and shapes: ``mean (N,3)``, ``identity_basis (3N,p)``, ``identity_std (p,) > 0``,
  ``expression_basis (3N,q)``, bounds ``(q,2)``, faces ``(M,3)`` using every vertex, all finite and
  read-only (models are shared between callers);
- the landmark map: ``(68,)`` in ``[-1, N)``, mapped vertices distinct, at least the 4 landmarks a
  camera fit needs (``ibug68``: at least the 17 inner-face points 28-36, 37-48 of nose and eyes);
- contour candidates: in range, the two sides disjoint, non-empty with ``contours``, each side on
  the side of the face its eye is on (ibug 37-42 right, 43-48 left: the subject's right and left);
- ``blendshapes``: the expressions are named blendshapes with ``[0, ...)`` bounds;
- a deterministic load: two loaders with the same parameters give equal arrays;
- clear errors: a missing or garbage ``path`` raises ``ModelError`` in one line, naming the path
  (where the loader can load here at all).
"""

from __future__ import annotations

import functools
import tempfile
import unittest
from pathlib import Path
from typing import Any

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.model import MorphableModel
from igl_face.registry import registry
from igl_face.testing import check

RIGHT_EYE = np.arange(36, 42)  # ibug 37-42 (0-based), the subject's right eye
LEFT_EYE = np.arange(42, 48)
INNER_FACE = np.r_[27:36, 36:48]  # nose and eyes: fixed points on every face model with ibug68


@functools.lru_cache(maxsize=1)
def synthetic_model() -> MorphableModel:
    """The fitting checks' small model, for loaders that read a file, with its eye landmarks moved to
    the sides of the face their contour candidates are on (the subject's right at ``x < 0``)."""
    import dataclasses

    from igl_face.testing.fitting import check_model

    m = check_model()
    lm = m.landmark_vertices.copy()
    V = m.mean
    others = set(np.delete(lm, np.r_[RIGHT_EYE, LEFT_EYE]).tolist())
    front = [i for i in np.argsort(-V[:, 2]) if i not in others]
    lm[RIGHT_EYE] = [i for i in front if V[i, 0] < -10][:6]
    lm[LEFT_EYE] = [i for i in front if V[i, 0] > 10][:6]
    return dataclasses.replace(m, landmark_vertices=lm, name="synthetic")


@functools.lru_cache(maxsize=8)
def _load(name: str) -> tuple[MorphableModel | None, dict[str, Any], str]:
    """``(model, params, why)``: the loaded model and the parameters used, or ``None`` and why."""
    cls = registry.get("model", name)
    try:
        return registry.create("model", name).load(), {}, ""  # type: ignore[attr-defined]
    except ModelError as exc:
        why = str(exc)
    if "path" not in cls.param_names():
        return None, {}, why
    from igl_face.fitting.model_io import save_model_npz

    d = Path(tempfile.mkdtemp(prefix="igl-face-model-check-"))
    path = save_model_npz(synthetic_model(), d / "synthetic.npz")
    try:
        params = {"path": str(path)}
        return registry.create("model", name, **params).load(), params, ""  # type: ignore[attr-defined]
    except ModelError as exc:
        return None, {}, f"{why}; and with a synthetic .npz: {exc}"


def _model(name: str) -> MorphableModel:
    model, _, why = _load(name)
    if model is None:
        raise unittest.SkipTest(f"model '{name}' cannot be loaded here: {why}")
    return model


@check("model")
def check_load_returns_a_model_or_model_error(kind: str, name: str) -> None:
    """load() returns a MorphableModel, or raises ModelError in one line (never another exception)."""
    try:
        m = registry.create("model", name).load()  # type: ignore[attr-defined]
    except ModelError as exc:
        assert str(exc) and "\n" not in str(exc), f"the error is not one line: {exc!r}"
        return
    except Exception as exc:  # the point of the check
        raise AssertionError(f"load() raised {type(exc).__name__}, not ModelError: {exc}") from exc
    assert isinstance(m, MorphableModel), f"load() returned {type(m).__name__}"


@check("model")
def check_arrays_and_shapes(kind: str, name: str) -> None:
    """Arrays of the documented shapes and dtypes, finite, read-only; faces use every vertex."""
    m = _model(name)
    n = m.n_vertices
    p, q = m.n_identity, m.n_expression
    expect = {"mean": (n, 3), "identity_basis": (3 * n, p), "identity_std": (p,),
              "expression_basis": (3 * n, q), "expression_bounds": (q, 2)}
    for attr, shape in expect.items():
        a = getattr(m, attr)
        assert a.shape == shape, f"{attr} has shape {a.shape}, expected {shape}"
        assert a.dtype == np.float64, f"{attr} is {a.dtype}, not float64"
        assert not a.flags.writeable, f"{attr} is writeable (models are shared)"
    for attr in ("mean", "identity_basis", "identity_std", "expression_basis"):
        assert np.isfinite(getattr(m, attr)).all(), f"{attr} has NaN or infinite values"
    assert (m.identity_std > 0).all(), "identity_std must be positive"
    assert p >= 1, "no identity components"
    F = m.faces
    assert F.ndim == 2 and F.shape[1] == 3 and F.dtype == np.int64, f"faces {F.shape} {F.dtype}"
    assert F.min() >= 0 and F.max() < n, "faces index outside the vertices"
    unused = n - np.unique(F).size
    assert unused == 0, f"{unused} vertices belong to no face"
    assert not (F[:, 0] == F[:, 1]).any() and not (F[:, 1] == F[:, 2]).any() and not (
        F[:, 0] == F[:, 2]).any(), "degenerate faces (a repeated vertex)"
    assert isinstance(m.units, str) and m.units, "units must be named"
    extent = float(np.ptp(m.mean, axis=0).max())
    assert extent > 0, "the mean shape is a point"
    assert float(np.abs(m.identity_basis).max()) < 10 * extent, (
        "a basis vector moves a vertex by more than ten times the face's size (corrupted?)")


@check("model")
def check_landmark_map(kind: str, name: str) -> None:
    """(68,) vertex indices in [-1, N), distinct where mapped; enough of them for a camera fit."""
    m = _model(name)
    lm = m.landmark_vertices
    assert lm.shape == (68,) and lm.dtype == np.int64, f"landmark_vertices {lm.shape} {lm.dtype}"
    assert lm.min() >= -1 and lm.max() < m.n_vertices, "landmark_vertices out of range"
    mapped = lm[lm >= 0]
    assert mapped.size >= 4, f"only {mapped.size} landmarks map to vertices; a camera fit needs 4"
    assert np.unique(mapped).size == mapped.size, "two landmarks map to the same vertex"
    if "ibug68" in registry.get("model", name).capabilities:
        missing = INNER_FACE[lm[INNER_FACE] < 0] + 1
        assert missing.size == 0, f"declares ibug68 but ibug points {missing.tolist()} have no vertex"


@check("model")
def check_contour_candidates(kind: str, name: str) -> None:
    """Contour candidates in range, disjoint, on the side of their eye; non-empty with ``contours``."""
    m = _model(name)
    r, left = m.contour_right, m.contour_left
    for side, c in (("right", r), ("left", left)):
        assert c.ndim == 1 and c.dtype == np.int64, f"contour_{side} {c.shape} {c.dtype}"
        assert c.size == 0 or (c.min() >= 0 and c.max() < m.n_vertices), f"contour_{side} out of range"
        assert np.unique(c).size == c.size, f"contour_{side} repeats a vertex"
    assert not np.intersect1d(r, left).size, "a vertex is a candidate on both sides"
    if "contours" in registry.get("model", name).capabilities:
        assert r.size and left.size, "declares contours but a side has no candidates"
    lm = m.landmark_vertices
    if r.size and left.size and (lm[RIGHT_EYE] >= 0).all() and (lm[LEFT_EYE] >= 0).all():
        re, le = m.mean[lm[RIGHT_EYE]].mean(axis=0), m.mean[lm[LEFT_EYE]].mean(axis=0)
        axis = le - re
        mid = (le + re) / 2
        assert ((m.mean[r] - mid) @ axis).mean() < 0, "contour_right is not on the right eye's side"
        assert ((m.mean[left] - mid) @ axis).mean() > 0, "contour_left is not on the left eye's side"


@check("model")
def check_expressions_match_capabilities(kind: str, name: str) -> None:
    """``blendshapes``: named blendshapes bounded below by 0; names match the components."""
    m = _model(name)
    assert len(m.expression_names) == m.n_expression, "one name per expression component"
    assert m.expression_kind in ("blendshapes", "pca")
    if "blendshapes" in registry.get("model", name).capabilities:
        assert m.expression_kind == "blendshapes" and m.n_expression >= 1, "declares blendshapes"
        assert (m.expression_bounds[:, 0] >= 0).all(), "blendshape weights must be bounded below by 0"


@check("model")
def check_deterministic_load(kind: str, name: str) -> None:
    """Two loaders with the same parameters give equal arrays (no hidden state, no randomness)."""
    _model(name)
    _, params, _ = _load(name)
    a = registry.create("model", name, **params).load()  # type: ignore[attr-defined]
    b = registry.create("model", name, **params).load()  # type: ignore[attr-defined]
    for attr in ("mean", "identity_basis", "identity_std", "expression_basis", "faces",
                 "landmark_vertices", "contour_right", "contour_left"):
        assert np.array_equal(getattr(a, attr), getattr(b, attr)), f"{attr} differs between two loads"
    assert a.expression_names == b.expression_names and a.name == b.name


@check("model")
def check_clear_errors(kind: str, name: str) -> None:
    """A missing path or a garbage file raises ModelError naming it, in one line."""
    cls = registry.get("model", name)
    if "path" not in cls.param_names():
        return
    # the error names the bad path when that is what stops the load (a loader that cannot load here
    # for another reason, say a missing landmark mapping, may say that instead: still one clear line)
    must_name = _load(name)[0] is not None
    with tempfile.TemporaryDirectory(prefix="igl-face-model-check-") as d:
        garbage = Path(d) / "garbage.npz"
        garbage.write_bytes(b"\x00not a model\xff" * 10)
        empty = Path(d) / "empty"
        empty.mkdir()
        for bad in (Path(d) / "missing", garbage, empty):
            try:
                registry.create("model", name, path=str(bad)).load()  # type: ignore[attr-defined]
            except ModelError as exc:
                msg = str(exc)
                assert bad.name in msg or not must_name, f"the error for {bad.name} does not name it: {msg}"
                assert "\n" not in msg, f"the error is not one line: {msg!r}"
                continue
            except Exception as exc:  # the point of the check
                raise AssertionError(f"path={bad.name}: {type(exc).__name__} instead of ModelError: "
                                     f"{exc}") from exc
            raise AssertionError(f"path={bad.name} loaded without an error")
