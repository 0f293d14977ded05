"""``fit_batch``: the vectorised fitter equals ``fit`` on every face, and bad faces stay local."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

import igl_face
from igl_face.errors import FitError, LandmarkError
from igl_face.fitting.batch_algebra import quaternion_from_rotation, rotation_from_quaternion
from igl_face.fitting.stages import CameraStage
from igl_face.registry import registry
from igl_face.testing.fitting import check_model, synthetic_faces


def _broken_batch(model, n=40, seed=5):
    """Synthetic faces plus every kind of bad one: missing landmarks, too few, collinear, infinite."""
    L, S, _, _ = synthetic_faces(model, n, noise_px=3.0, seed=seed)
    rng = np.random.default_rng(seed)
    for i in range(0, n, 4):
        L[i, rng.choice(68, 8, replace=False)] = np.nan  # missing landmarks: still fitted
    L[1] = np.nan
    L[1, 30:33] = [[100, 100], [120, 130], [140, 90]]  # only 3 usable landmarks
    L[2, :, 1] = 200.0  # collinear
    L[3, 40] = np.inf
    S[5] = (0, 480)  # a bad image size
    return L, S


def _compare(model, L, S, block_size=256, **opts):
    res = igl_face.fit_batch(L, S, model=model, block_size=block_size, **opts)
    assert len(res) == len(L)
    for i in range(len(L)):
        try:
            want = igl_face.fit(L[i], tuple(int(v) for v in S[i]), model=model, **opts)
        except igl_face.IglFaceError as exc:
            assert res.status[i] in ("invalid", "failed"), (i, res.status[i])
            # the same message as fit's, with the face's name in place of "landmarks"
            assert res.message[i].split(":", 1)[1] == str(exc).split(":", 1)[1]
            assert np.isnan(res.identity[i]).all() and np.isnan(res.rms_residual_px[i])
            with pytest.raises(FitError):
                res.result(i)
            continue
        assert res.status[i] == ("ok" if want.converged else "not-converged"), (i, res.message[i])
        got = res.result(i)
        assert got.iterations == want.iterations, f"face {i}: {got.iterations} vs {want.iterations}"
        assert np.abs(got.vertices - want.vertices).max() < 0.01, f"face {i}: vertices differ"
        np.testing.assert_allclose(got.camera.matrix, want.camera.matrix, rtol=1e-7, atol=1e-9)
        np.testing.assert_array_equal(got.correspondences, want.correspondences)
        assert got.rms_residual_px == pytest.approx(want.rms_residual_px, rel=1e-7)
        assert res.rms_residual_px[i] == pytest.approx(want.rms_residual_px, rel=1e-7)
    return res


def test_fit_batch_equals_fit_per_face():
    """Every face's fit equals fit's, whatever iteration it stops at, with bad faces among them."""
    model = check_model()
    L, S = _broken_batch(model)
    res = _compare(model, L, S, block_size=16)  # several blocks, each with faces leaving early
    assert set(res.status[[1, 2, 3, 5]]) == {"invalid"}
    assert res.ok.sum() == len(L) - 4
    assert len(set(res.iterations[res.ok].tolist())) >= 2, "the faces should stop at different iterations"


@pytest.mark.parametrize("opts", [
    {"refine": None, "max_iterations": 3},  # coordinate descent, faces stopped unconverged
    {"camera": "affine", "contour": "none"},
    {"camera": "perspective"},  # a camera model without a vectorised form: the loop over faces
])
def test_fit_batch_equals_fit_other_stages(opts):
    model = check_model()
    L, S = _broken_batch(model, n=16, seed=9)
    res = _compare(model, L, S, **opts)
    if opts.get("max_iterations") == 3:
        assert (res.status == "not-converged").any()
        assert all("not converged" in m for m in res.message[res.status == "not-converged"])


class _Picky(CameraStage):
    """A third-party camera stage (no batched form) that cannot fit faces left of x = 300."""

    name = "picky"

    def __init__(self) -> None:
        pass

    def run(self, state):
        if np.nanmean(state.landmarks[:, 0]) < 300:
            raise FitError("picky: the face is too far left")
        return registry.create("camera", "scaled-orthographic").run(state)


def test_a_failing_face_does_not_spoil_the_batch():
    model = check_model()
    L, S, _, _ = synthetic_faces(model, 12, noise_px=1.0, seed=2)
    L[[3, 7], :, 0] -= 200.0
    res = igl_face.fit_batch(L, S, model=model, camera=_Picky())
    assert list(np.flatnonzero(res.status == "failed")) == [3, 7]
    assert all(m == "picky: the face is too far left" for m in res.message[[3, 7]])
    good = np.setdiff1d(np.arange(12), [3, 7])
    alone = igl_face.fit_batch(L[good], S[good], model=model, camera=_Picky())
    np.testing.assert_allclose(res.identity[good], alone.identity, rtol=1e-12)
    assert (alone.status == "ok").all()


def test_batch_result_arrays():
    model = check_model()
    L, S, _, _ = synthetic_faces(model, 6, seed=4)
    res = igl_face.fit_batch(L, S, model=model)
    q = res.quaternion
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(rotation_from_quaternion(q), res.rotation, atol=1e-12)
    np.testing.assert_allclose(quaternion_from_rotation(res.rotation), q, atol=1e-12)
    assert res.identity.shape == (6, model.n_identity) and res.expression.shape == (6, model.n_expression)
    with pytest.raises(LandmarkError, match=r"\(B,68,2\)"):
        igl_face.fit_batch(L[:, :60], S[:, :2], model=model)
    empty = igl_face.fit_batch(np.zeros((0, 68, 2)), np.zeros((0, 2)), model=model)
    assert len(empty) == 0


@pytest.mark.needs_data
def test_fit_batch_equals_fit_on_the_surrey_model():
    """The default pipeline on the Surrey Face Model: synthetic faces and the shared photos."""
    data_path("sfm/sfm_shape_3448.bin")
    from igl_face.fitting.landmarks import load_landmarks

    model = igl_face.load_model("sfm")
    L, S = _broken_batch(model, n=24, seed=3)
    faces = data_path("faces")
    photos = [load_landmarks(faces / f"{n}.pts") for n in ("image_0010", "einstein", "takeo")]
    L = np.concatenate([L, np.stack(photos)])
    S = np.concatenate([S, [[1280, 1024], [817, 1024], [150, 225]]])
    res = _compare(model, L, S)
    assert res.ok[-3:].all()
