"""Conformance checks for ``deformer`` plugins, run over every registered deformer.

Each check builds a small test case in code (an open tube with a fixed ring and a dragged ring of
handles; for plugins that declare ``needs_model``, the same tube as the mean of a small random
morphable model) and asserts a property of the deformer interface (``igl_face.deform``):

- rest targets give back the rest mesh; hard handles are met (``approximate_handles``: the handle
  error drops well below its rest value on targets the model can reach);
- inputs are not modified; repeated solves are deterministic;
- a rigid motion of mesh and targets moves the result rigidly (``rigid_invariant``);
- soft handles pull harder with larger weights (``soft_handles``); surface-point handles move that
  very point (``surface_handles``);
- bad handles, targets and meshes raise ``IglFaceError`` subclasses, never other exceptions.

Distances are relative to the bounding-box diagonal of the test mesh.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import numpy as np

from igl_face.deform import Deformer
from igl_face.deform.handles import Handles
from igl_face.errors import IglFaceError
from igl_face.mesh import Mesh
from igl_face.mesh.transform import axis_angle_matrix
from igl_face.registry import registry
from igl_face.testing import check

REST_TOL = 1e-9
HARD_TOL = 1e-9
RIGID_TOL = 1e-7
APPROX_GAIN = 0.1  # approximate handles: the error must fall below this fraction of the rest error


# ---- test cases ---------------------------------------------------------------------------------
def tube(n_around: int = 12, n_along: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """An open bumpy tube along z: ``V (n_around*n_along, 3)``, ``F (2*n_around*(n_along-1), 3)``."""
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, 3, n_along)
    A, Z = np.meshgrid(a, z)
    r = 1 + 0.08 * np.sin(3 * A) * np.cos(2 * Z)
    V = np.c_[(r * np.cos(A)).ravel(), (r * np.sin(A)).ravel(), Z.ravel()]
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_along - 1))
    v0 = (j * n_around + i).ravel()
    v1 = (j * n_around + (i + 1) % n_around).ravel()
    v2 = v0 + n_around
    v3 = v1 + n_around
    F = np.r_[np.c_[v0, v1, v3], np.c_[v0, v3, v2]]
    return V, F


@functools.cache
def _model() -> Any:
    """A small random morphable model in millimetres: the tube (100 mm across) as its mean."""
    from igl_face.fitting.model import MorphableModel

    V, F = tube()
    rng = np.random.default_rng(7)
    # smooth random fields (polynomials of degree <= 2 of the rest positions), ~5 mm per deviation
    feats = np.c_[V, V**2, V[:, [0]] * V[:, [2]], V[:, [1]] * V[:, [2]]]

    def fields(k: int) -> np.ndarray:
        return np.stack([(feats @ rng.normal(size=(feats.shape[1], 3))).ravel() for _ in range(k)], 1)

    return MorphableModel(
        mean=50.0 * V, identity_basis=fields(6), identity_std=np.full(6, 5.0), expression_basis=fields(2),
        faces=F, landmark_vertices=np.full(68, -1), contour_right=np.zeros(0, np.int64),
        contour_left=np.zeros(0, np.int64), name="conformance-tube",
    )


class Case:
    """A test mesh, handles at rest, and moved targets for one deformer."""

    def __init__(self, mesh: Mesh, handles: Handles, moved: np.ndarray, model: Any = None) -> None:
        self.mesh, self.handles, self.moved, self.model = mesh, handles, moved, model

    @property
    def diag(self) -> float:
        return self.mesh.bbox_diagonal


def _caps(name: str) -> frozenset[str]:
    return registry.get("deformer", name).capabilities


def _deformer(name: str) -> Deformer:
    obj = registry.get("deformer", name)()
    assert isinstance(obj, Deformer), "not a Deformer"
    return obj


def _ring_handles(V: np.ndarray, n_around: int = 12) -> Handles:
    n = len(V)
    idx = np.r_[np.arange(n_around), np.arange(n - n_around, n)]
    groups = np.r_[np.zeros(n_around, np.int64), np.ones(n_around, np.int64)]
    return Handles.at_rest(V, idx, groups=groups)


def case_for(name: str) -> Case:
    """The standard test case for deformer ``name`` (a model instance if it ``needs_model``)."""
    if "needs_model" in _caps(name):
        model = _model()
        mesh = model.mesh()
        h = _ring_handles(mesh.V)
        rng = np.random.default_rng(3)
        other = model.shape(rng.normal(size=model.n_identity) * 0.8, np.full(model.n_expression, 0.3))
        moved = h.points(other)
        return Case(mesh, h, moved, model)
    V, F = tube()
    mesh = Mesh(V, F)
    h = _ring_handles(V)
    moved = h.targets.copy()
    top = h.groups == 1
    c = moved[top].mean(axis=0)
    moved[top] = (moved[top] - c) @ axis_angle_matrix([0.3, 0.2, 1.0], 0.7).T + c + [0.4, -0.2, 0.3]
    return Case(mesh, h, moved)


def _handle_error(h: Handles, X: np.ndarray, targets: np.ndarray) -> float:
    return float(np.linalg.norm(h.points(X) - targets, axis=1).max())


def _check_output(X: object, mesh: Mesh) -> np.ndarray:
    assert isinstance(X, np.ndarray), f"solve returned {type(X).__name__}, not an ndarray"
    assert X.shape == (mesh.n_vertices, 3), f"solve returned shape {X.shape}, expected {(mesh.n_vertices, 3)}"
    assert X.dtype == np.float64, f"solve returned dtype {X.dtype}, expected float64"
    assert np.isfinite(X).all(), "solve returned non-finite vertices"
    return X


def _assert_met(name: str, c: Case, X: np.ndarray, targets: np.ndarray, what: str) -> None:
    err = _handle_error(c.handles, X, targets)
    if "approximate_handles" in _caps(name):
        rest = _handle_error(c.handles, c.mesh.V, targets)
        assert err <= APPROX_GAIN * rest, (
            f"{what}: approximate handles reduce the error only from {rest:.3g} to {err:.3g}"
        )
    else:
        assert err <= HARD_TOL * c.diag, f"{what}: hard handles missed by {err / c.diag:.3g} x diagonal"


# ---- checks ----------------------------------------------------------------------------------
@check("deformer")
def check_deformer_rest(kind: str, name: str) -> None:
    """Targets at the rest positions give back the rest mesh, as a new float64 (n,3) array."""
    c = case_for(name)
    p = _deformer(name).prepare(c.mesh, c.handles)
    X = _check_output(p.solve(c.handles.targets), c.mesh)
    assert X is not c.mesh.V, "solve returned the mesh's own vertex array"
    err = float(np.abs(X - c.mesh.V).max())
    assert err <= REST_TOL * c.diag, f"rest targets moved the mesh by {err / c.diag:.3g} x diagonal"


@check("deformer")
def check_deformer_hard_handles(kind: str, name: str) -> None:
    """Hard handles are met (approximate_handles: the error drops below a tenth of its rest value)."""
    c = case_for(name)
    p = _deformer(name).prepare(c.mesh, c.handles)
    X = _check_output(p.solve(c.moved), c.mesh)
    _assert_met(name, c, X, c.moved, "moved targets")
    if "iterative" in _caps(name):
        X2 = _check_output(p.solve(c.moved, initial=X), c.mesh)
        _assert_met(name, c, X2, c.moved, "solve from an initial guess")
    d = _check_output(_deformer(name).deform(c.mesh, c.handles.with_targets(c.moved)), c.mesh)
    assert np.abs(d - X).max() <= 1e-12 * c.diag, "deform() differs from prepare().solve()"


@check("deformer")
def check_deformer_inputs_unchanged(kind: str, name: str) -> None:
    """prepare and solve modify neither the mesh, the handles, the targets nor the initial guess."""
    c = case_for(name)
    mesh = c.mesh
    h = c.handles
    saved = [a.copy() for a in (mesh.V, mesh.F, h.vertex_ids, h.bary, h.targets, h.groups)]
    targets = np.array(c.moved, copy=True)
    targets_saved = targets.copy()
    p = _deformer(name).prepare(mesh, h)
    X = p.solve(targets)
    initial = np.array(X, copy=True)
    initial_saved = initial.copy()
    p.solve(targets, initial=initial)
    now = (mesh.V, mesh.F, h.vertex_ids, h.bary, h.targets, h.groups)
    for label, a, b in zip(("V", "F", "vertices", "bary", "targets", "groups"), saved, now, strict=True):
        assert np.array_equal(a, b), f"the {label} array was modified"
    assert np.array_equal(targets, targets_saved), "the caller's targets array was modified"
    assert np.array_equal(initial, initial_saved), "the caller's initial array was modified"
    X[:] = 0.0
    assert np.array_equal(mesh.V, saved[0]), "the returned array shares memory with the mesh"


@check("deformer")
def check_deformer_deterministic(kind: str, name: str) -> None:
    """Repeated solves give the same result, whatever was solved in between."""
    c = case_for(name)
    p = _deformer(name).prepare(c.mesh, c.handles)
    a = p.solve(c.moved)
    mid = 0.5 * (c.moved + c.handles.targets)
    p.solve(mid)
    b = p.solve(c.moved)
    assert np.abs(a - b).max() <= 1e-12 * c.diag, "a second solve with the same targets differs"
    q = _deformer(name).prepare(c.mesh, c.handles)
    assert np.abs(q.solve(c.moved) - a).max() <= 1e-12 * c.diag, "a second prepare gives a different result"


@check("deformer")
def check_deformer_rigid_invariance(kind: str, name: str) -> None:
    """A rigid motion of mesh and targets moves the result by the same motion (rigid_invariant)."""
    if "rigid_invariant" not in _caps(name):
        return
    c = case_for(name)
    R = axis_angle_matrix([1.0, -2.0, 0.5], 1.1)
    t = np.array([3.0, -1.0, 2.0])
    X = _deformer(name).prepare(c.mesh, c.handles).solve(c.moved)
    mesh2 = Mesh(c.mesh.V @ R.T + t, c.mesh.F)
    h2 = Handles(c.handles.vertex_ids, c.handles.bary, c.handles.targets @ R.T + t, None, c.handles.groups)
    X2 = _deformer(name).prepare(mesh2, h2).solve(c.moved @ R.T + t)
    err = float(np.abs(X2 - (X @ R.T + t)).max())
    assert err <= RIGID_TOL * c.diag, f"a rigid motion of the inputs changed the result by {err / c.diag:.3g}"


@check("deformer")
def check_deformer_soft_handles(kind: str, name: str) -> None:
    """Soft handles pull closer to their targets as their weights grow (soft_handles)."""
    if "soft_handles" not in _caps(name):
        return
    c = case_for(name)
    rng = np.random.default_rng(11)
    w = rng.uniform(0.5, 2.0, c.handles.k)
    errs = []
    for s in (1e-2, 1.0, 1e2, 1e4):
        h = c.handles.with_weights(w * s)
        X = _check_output(_deformer(name).prepare(c.mesh, h).solve(c.moved), c.mesh)
        errs.append(_handle_error(h, X, c.moved))
    for a, b in itertools.pairwise(errs):
        assert b <= a * (1 + 1e-9) + 1e-12 * c.diag, f"handle errors {errs} do not fall as weights grow"
    assert errs[-1] < errs[0], f"handle errors {errs} do not fall as weights grow"
    rest = c.handles.with_weights(w)
    X = _deformer(name).prepare(c.mesh, rest).solve(c.handles.targets)
    err = float(np.abs(X - c.mesh.V).max())
    assert err <= REST_TOL * c.diag, f"soft handles at rest moved the mesh by {err / c.diag:.3g}"


@check("deformer")
def check_deformer_surface_handles(kind: str, name: str) -> None:
    """Handles at surface points (face, barycentrics) move that very point (surface_handles)."""
    if "surface_handles" not in _caps(name):
        return
    c = case_for(name)
    F = c.mesh.F
    rng = np.random.default_rng(5)
    fixed = np.flatnonzero(c.handles.groups == 0)
    used = set(c.handles.vertex_ids[fixed, 0].tolist())
    free_faces = [f for f in range(len(F)) if not used.intersection(F[f].tolist())]
    faces = rng.choice(free_faces, 4, replace=False)
    bary = rng.dirichlet([2.0, 2.0, 2.0], size=4)
    sv = Handles.from_surface_points(F, faces, bary, np.zeros((4, 3)))
    vertices = np.r_[c.handles.vertex_ids[fixed], sv.vertex_ids]
    bb = np.r_[c.handles.bary[fixed], sv.bary]
    rest = Handles(vertices, bb, np.zeros((len(bb), 3)))
    rest = rest.with_targets(rest.points(c.mesh.V))
    p = _deformer(name).prepare(c.mesh, rest)
    X = _check_output(p.solve(rest.targets), c.mesh)
    err = float(np.abs(X - c.mesh.V).max())
    assert err <= REST_TOL * c.diag, f"surface handles at rest moved the mesh by {err / c.diag:.3g}"
    moved = rest.targets.copy()
    if c.model is not None:
        other = c.model.shape(rng.normal(size=c.model.n_identity) * 0.8)
        moved = rest.points(other)
    else:
        moved[len(fixed):] += rng.normal(size=(4, 3)) * 0.05 * c.diag
    X = _check_output(p.solve(moved), c.mesh)
    sc = Case(c.mesh, rest, moved, c.model)
    _assert_met(name, sc, X, moved, "surface handles")


@check("deformer")
def check_deformer_bad_handles(kind: str, name: str) -> None:
    """Bad handles, targets and meshes raise IglFaceError subclasses with a message."""
    c = case_for(name)
    n = c.mesh.n_vertices

    def expect(what: str, fn: Any) -> None:
        try:
            fn()
        except IglFaceError as exc:
            assert str(exc), f"{what}: the error has no message"
            return
        except Exception as exc:
            raise AssertionError(f"{what}: raised {type(exc).__name__}: {exc}, not an IglFaceError") from exc
        raise AssertionError(f"{what}: no error raised")

    d = _deformer(name)
    out = Handles.from_vertices(np.r_[0, n + 3], np.zeros((2, 3)))
    expect("a handle vertex out of range", lambda: d.prepare(c.mesh, out))
    neg = Handles.from_vertices(np.r_[-1, 2], np.zeros((2, 3)))
    expect("a negative handle vertex", lambda: d.prepare(c.mesh, neg))
    expect("handles that are not Handles", lambda: d.prepare(c.mesh, np.arange(3)))  # type: ignore[arg-type]
    expect("a mesh that is not a Mesh", lambda: d.prepare(c.mesh.V, c.handles))  # type: ignore[arg-type]
    p = d.prepare(c.mesh, c.handles)
    bad = c.moved.copy()
    bad[1, 2] = np.nan
    expect("NaN targets", lambda: p.solve(bad))
    expect("infinite targets", lambda: p.solve(np.where(np.isnan(bad), np.inf, bad)))
    expect("targets with too many rows", lambda: p.solve(np.r_[c.moved, c.moved[:1]]))
    expect("targets with two columns", lambda: p.solve(c.moved[:, :2]))
    expect("non-numeric targets", lambda: p.solve(np.full(c.moved.shape, "x")))
    if "iterative" in _caps(name):
        expect("an initial guess of the wrong shape", lambda: p.solve(c.moved, initial=np.zeros((3, 3))))
    if "needs_model" in _caps(name):
        plain = Mesh(c.mesh.V, c.mesh.F)
        expect("a mesh that is not a model instance", lambda: d.prepare(plain, c.handles))
