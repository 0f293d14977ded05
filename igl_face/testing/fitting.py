"""Conformance checks for the fitter's stage kinds (camera, contour, expression, identity, refine).

Every check builds a small synthetic model (an ellipsoid 'head' with a smooth random basis) and
noise-free landmarks of a known face and camera, runs the registered stage and asserts what any
stage of that kind must do: return states of the right type without touching its input, be
deterministic, and recover (camera) or get closer to (coefficients) the known answer.
"""

from __future__ import annotations

import functools

import numpy as np

from igl_face.fitting.batch_state import BatchState
from igl_face.fitting.camera import Camera, CameraModel, rotation_from_euler
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.outline import contour_landmarks
from igl_face.fitting.state import FitState
from igl_face.registry import registry
from igl_face.testing import check


@functools.lru_cache(maxsize=1)
def check_model() -> MorphableModel:
    """A small synthetic model for the checks (deterministic)."""
    rng = np.random.default_rng(0)
    th, ph = np.meshgrid(np.linspace(0.15, np.pi - 0.15, 14), np.linspace(0, 2 * np.pi, 20, endpoint=False),
                         indexing="ij")
    V = np.column_stack([70 * np.sin(th).ravel() * np.sin(ph).ravel(), 90 * np.cos(th).ravel(),
                         60 * np.sin(th).ravel() * np.cos(ph).ravel()])
    n_t, n_p = th.shape
    F = []
    for i in range(n_t - 1):
        for j in range(n_p):
            a, b = i * n_p + j, i * n_p + (j + 1) % n_p
            F += [[a, b, a + n_p], [b, b + n_p, a + n_p]]
    V.shape[0]
    X = V / [70.0, 90.0, 60.0]
    feats = np.column_stack([X, X**2, X[:, [0]] * X[:, [1]]])
    B = np.column_stack([(feats @ rng.normal(0, 1.5, (feats.shape[1], 3))).ravel() for _ in range(6)])
    c = np.array([0.0, -40.0, 55.0])
    w = np.exp(-((V - c) ** 2).sum(1) / (2 * 25.0**2))
    E = np.column_stack([(w[:, None] * d).ravel() for d in ([0, -8.0, 0], [5.0, 0, 2.0])])
    front = np.flatnonzero(V[:, 2] > 25)
    lm = np.full(68, -1)
    mapped = [8, *[i for i in range(17, 68) if i not in (60, 64)]]
    lm[mapped] = rng.choice(front, len(mapped), replace=False)
    right = np.flatnonzero((X[:, 0] < -0.7) & (X[:, 1] < 0.4))
    left = np.flatnonzero((X[:, 0] > 0.7) & (X[:, 1] < 0.4))
    return MorphableModel(V, B, np.ones(6), E, np.array(F), lm, right, left, name="check")


PINHOLE_FOCAL = 700.0
"""Focal length (pixels) of the pinhole views given to cameras with the ``perspective`` capability."""


def _case(seed: int = 1, pinhole: bool = False) -> tuple[FitState, Camera, np.ndarray, np.ndarray]:
    """A view of a known face: the start state (mean, no camera), the camera and coefficients.
    ``pinhole``: seen by a pinhole camera of focal length ``PINHOLE_FOCAL`` at 350 mm."""
    from igl_face.fitting.api import initial_state

    model = check_model()
    rng = np.random.default_rng(seed)
    a = rng.standard_normal(model.n_identity)
    e = np.array([0.5, 0.3])
    cam = Camera(2.0, rotation_from_euler(20.0, -8.0, 5.0), [320.0, 240.0])
    if pinhole:
        from igl_face.fitting.perspective import PerspectiveCamera

        cam = PerspectiveCamera.from_scaled_orthographic(cam, PINHOLE_FOCAL, [320.0, 240.0])
    V = model.shape(a, e)
    L = np.full((68, 2), np.nan)
    m = model.landmark_vertices >= 0
    L[m] = cam.project(V[model.landmark_vertices[m]])
    xy = cam.project(V)
    for i in contour_landmarks():
        side = model.contour_right if i < 8 else model.contour_left
        L[i] = xy[side[i % 8 % side.size]]
    return initial_state(L, (640, 480), model), cam, a, e


def _snapshot(s: FitState) -> tuple:
    return (s.landmarks.copy(), s.identity.copy(), s.expression.copy(), s.correspondences.copy(),
            s.weights.copy(), s.camera)


def _same(before: tuple, s: FitState) -> bool:
    a = _snapshot(s)
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(before[:5], a[:5], strict=True)) and (
        before[5] is a[5])


def _rms(s: FitState) -> float:
    idx = s.active
    V = s.model.shape(s.identity, s.expression)
    r = s.camera.project(V[s.correspondences[idx]]) - s.landmarks[idx]
    return float(np.sqrt((r * r).sum(1).mean()))


@check("camera")
def check_camera_recovers_exact_camera(kind: str, name: str) -> None:
    """On noise-free landmarks of the true shape the camera reproduces them, without mutation.

    A camera with the ``perspective`` capability sees a pinhole view and is told its focal length
    through its ``focal_px`` parameter; the others see a scaled orthographic view."""
    pinhole = "perspective" in registry.get(kind, name).capabilities
    params = {"focal_px": PINHOLE_FOCAL} if pinhole else {}
    state, _cam, a, e = _case(pinhole=pinhole)
    state = state.replace(identity=a, expression=e)
    before = _snapshot(state)
    out = registry.create(kind, name, **params).run(state)
    assert isinstance(out, FitState) and isinstance(out.camera, CameraModel), \
        "must return a state with a camera (a CameraModel)"
    assert _same(before, state), "modified its input state"
    assert _rms(out) < 1e-6, f"residual {_rms(out):.3g} px on noise-free landmarks"
    again = registry.create(kind, name, **params).run(state)
    np.testing.assert_allclose(again.camera.matrix, out.camera.matrix, err_msg="not deterministic")


@check("contour")
def check_contour_changes_only_outline(kind: str, name: str) -> None:
    """Only the outline landmarks' correspondences change, to valid vertices, deterministically."""
    state, cam, a, e = _case()
    state = state.replace(camera=cam, identity=a, expression=e)
    before = _snapshot(state)
    out = registry.create(kind, name).run(state)
    assert isinstance(out, FitState), "must return a FitState"
    assert _same(before, state), "modified its input state"
    inner = np.setdiff1d(np.arange(68), contour_landmarks())
    assert np.array_equal(out.correspondences[inner], state.correspondences[inner]), "changed inner landmarks"
    assert np.array_equal(out.weights[inner], state.weights[inner]), "changed inner weights"
    c = out.correspondences[contour_landmarks()]
    assert ((c == -1) | ((c >= 0) & (c < state.model.n_vertices))).all(), "invalid vertex ids"
    again = registry.create(kind, name).run(state)
    assert np.array_equal(again.correspondences, out.correspondences), "not deterministic"


@check("expression")
def check_expression_moves_towards_truth(kind: str, name: str) -> None:
    """With the true camera and identity, the expression fits the landmarks better than none."""
    state, cam, a, _e = _case()
    state = state.replace(camera=cam, identity=a)
    before = _snapshot(state)
    out = registry.create(kind, name).run(state)
    m = state.model
    assert _same(before, state), "modified its input state"
    assert out.expression.shape == (m.n_expression,) and np.isfinite(out.expression).all()
    lo, hi = m.expression_bounds.T
    assert ((out.expression >= lo - 1e-12) & (out.expression <= hi + 1e-12)).all(), "violates the bounds"
    assert _rms(out) < _rms(state), "did not reduce the residual"


@check("identity")
def check_identity_shared_and_better(kind: str, name: str) -> None:
    """One identity for every view, with a lower residual than the mean shape."""
    s1, c1, a, e = _case(1)
    s2 = s1.replace(camera=Camera(1.5, rotation_from_euler(-25.0, 5.0, 0.0), [300.0, 200.0]))
    V = s1.model.shape(a, e)
    L2 = np.full((68, 2), np.nan)
    idx = s1.active
    L2[idx] = s2.camera.project(V[s1.correspondences[idx]])
    views = [s1.replace(camera=c1, expression=e), s2.replace(landmarks=L2, expression=e)]
    before = [_snapshot(v) for v in views]
    out = registry.create(kind, name).run(views)
    assert isinstance(out, tuple) and len(out) == 2, "must return one state per view"
    assert all(_same(b, v) for b, v in zip(before, views, strict=True)), "modified its input states"
    assert np.array_equal(out[0].identity, out[1].identity), "identity not shared"
    assert out[0].identity.shape == (s1.model.n_identity,)
    assert _rms(out[0]) < _rms(views[0]) and _rms(out[1]) < _rms(views[1]), "did not reduce the residual"


@check("refine")
def check_refine_does_not_increase_residual(kind: str, name: str) -> None:
    """From a rough start the refinement lowers the residual and keeps the identity shared."""
    state, cam, _a, _e = _case()
    rough = Camera(cam.scale * 1.05, rotation_from_euler(15.0, -5.0, 3.0), cam.translation + 3.0)
    start = state.replace(camera=rough)
    before = _snapshot(start)
    out = registry.create(kind, name).run([start])
    assert isinstance(out, tuple) and len(out) == 1 and isinstance(out[0].camera, CameraModel)
    assert _same(before, start), "modified its input state"
    assert _rms(out[0]) < _rms(start), "did not reduce the residual"


@check("refine")
def check_refine_works_with_a_pinhole_camera(kind: str, name: str) -> None:
    """The refinement takes any camera through its parameterisation: a rough pinhole start."""
    from igl_face.fitting.perspective import PerspectiveCamera

    state, cam, _a, _e = _case(pinhole=True)
    rough = PerspectiveCamera(rotation_from_euler(15.0, -5.0, 3.0), cam.offset + np.array([3.0, -2.0, 20.0]),
                              cam.focal, cam.principal)
    start = state.replace(camera=rough)
    before = _snapshot(start)
    out = registry.create(kind, name).run([start])
    assert isinstance(out[0].camera, CameraModel), "must return a camera (a CameraModel)"
    assert _same(before, start), "modified its input state"
    assert _rms(out[0]) < 0.5 * _rms(start), "did not reduce the residual of a pinhole view"


def synthetic_faces(model: MorphableModel, n: int, *, noise_px: float = 3.0, seed: int = 0,
                    image_size: tuple[int, int] = (640, 480)) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """``n`` random faces of ``model`` seen by random cameras, as 68 landmarks with pixel noise.

    Identities from the prior, blendshape weights ``|N(0, 0.3)|`` (PCA: ``N(0, 0.5)``), yaw within
    40 degrees, pitch 20, roll 15, the face about 200 px wide in a ``image_size`` image; the mapped
    landmarks are their vertices' projections, each outline landmark the projection of one of
    its side's contour vertices (alternating along the side). Returns ``landmarks (n,68,2)``,
    ``image_sizes (n,2)``, ``identity (n,p)`` and ``expression (n,q)``, deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    p, q = model.n_identity, model.n_expression
    a = rng.standard_normal((n, p))
    blend = model.expression_kind == "blendshapes"
    e = np.abs(rng.normal(0, 0.3, (n, q))) if blend else rng.normal(0, 0.5, (n, q))
    width = float(np.ptp(model.mean[:, 0])) or 1.0
    L = np.full((n, 68, 2), np.nan)
    mk = np.flatnonzero(model.landmark_vertices >= 0)
    out = contour_landmarks()
    w, h = image_size
    for i in range(n):
        cam = Camera(rng.uniform(150, 250) / width,
                     rotation_from_euler(rng.uniform(-40, 40), rng.uniform(-20, 20), rng.uniform(-15, 15)),
                     [w / 2 + rng.uniform(-40, 40), h / 2 + rng.uniform(-40, 40)])
        V = model.shape(a[i], e[i])
        L[i, mk] = cam.project(V[model.landmark_vertices[mk]])
        for j in out:
            side = model.contour_right if j < 8 else model.contour_left
            if side.size:
                L[i, j] = cam.project(V[side[(j % 9) * side.size // 9]][None])[0]
    L += rng.normal(0, noise_px, L.shape)
    return L, np.tile(np.array(image_size, np.int64), (n, 1)), a, e


# ---- batched stages ---------------------------------------------------------------------------
def _batch_case(kind: str, n: int = 12) -> BatchState:
    """A batch of ``n`` views of known faces, some missing landmarks, prepared for ``kind``:
    coefficients set (camera), a camera too (contour), correspondences too (the others)."""
    from igl_face.fitting.api import initial_state

    model = check_model()
    rng = np.random.default_rng(7)
    L, S, a, e = synthetic_faces(model, n, noise_px=1.0, seed=11)
    for i in range(1, n, 3):
        L[i, rng.choice(np.arange(17, 68), 5, replace=False)] = np.nan
    states = []
    for i in range(n):
        s = initial_state(L[i], tuple(S[i]), model).replace(identity=0.7 * a[i], expression=0.7 * e[i])
        if kind != "camera":
            s = registry.create("camera", "scaled-orthographic").run(s)
        if kind not in ("camera", "contour"):
            s = registry.create("contour", "model-contour").run(s)
        states.append(s)
    return BatchState.from_states(states)


def _assert_batches_equal(got: BatchState, want: BatchState, what: str) -> None:
    def close(x: np.ndarray, y: np.ndarray, field: str) -> None:
        scale = max(float(np.max(np.abs(y), initial=0.0)), 1.0)
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-9 * scale, err_msg=f"{what}: {field} differs")

    assert len(got) == len(want), f"{what}: {len(got)} faces out of {len(want)}"
    close(got.identity, want.identity, "identity")
    close(got.expression, want.expression, "expression")
    assert np.array_equal(got.correspondences, want.correspondences), f"{what}: correspondences differ"
    close(got.weights, want.weights, "weights")
    assert (got.camera is None) == (want.camera is None), f"{what}: camera set in one only"
    if want.camera is not None:
        close(got.camera.matrix, want.camera.matrix, "camera matrix")
        close(got.camera.translation, want.camera.translation, "camera translation")
    assert np.array_equal(got.failed, want.failed), f"{what}: different faces failed"


@check("camera")
@check("contour")
@check("expression")
@check("identity")
@check("refine")
def check_batched_equals_loop(kind: str, name: str) -> None:
    """``run_batch`` on a batch equals ``run`` on each face (to 1e-9 relative), input untouched."""
    batch = _batch_case(kind)
    fields = ("identity", "expression", "correspondences", "weights")
    before = [getattr(batch, f).copy() for f in fields]
    stage = registry.create(kind, name)
    got = stage.run_batch(batch)
    assert isinstance(got, BatchState), "run_batch must return a BatchState"
    for x, f in zip(before, fields, strict=True):
        assert np.array_equal(x, getattr(batch, f)), "run_batch modified its input batch"
    if kind in ("identity", "refine"):
        singles = [stage.run([batch.state(i)])[0] for i in range(len(batch))]
    else:
        singles = [stage.run(batch.state(i)) for i in range(len(batch))]
    _assert_batches_equal(got, BatchState.from_states(singles), f"{kind} '{name}' batched vs single")
    sub = stage.run_batch(batch.take(np.array([2, 0])))  # any subset, in any order
    _assert_batches_equal(sub, BatchState.from_states([singles[2], singles[0]]),
                          f"{kind} '{name}' on a subset")
