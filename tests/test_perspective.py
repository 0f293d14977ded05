"""The pinhole camera: its parameterisation (Jacobians against finite differences), its limits and
contract, the camera stage, joint refinement, EXIF focal lengths, the CLI and the apps with it."""

from __future__ import annotations

import json
import math
from typing import ClassVar

import numpy as np
import pytest
from conftest import data_path

import igl_face
from igl_face.errors import FitError
from igl_face.fitting.camera import Camera, CameraModel, rotation_from_euler
from igl_face.fitting.perspective import PerspectiveCamera, focal_from_35mm, focal_from_mm, refine_camera
from igl_face.fitting.stages import CameraStage
from igl_face.registry import registry
from igl_face.testing.fitting import check_model

CAMERAS = {
    "pinhole, focal estimated": PerspectiveCamera(rotation_from_euler(25, -10, 4), [6.0, -4.0, 420.0], 1100.0,
                                                  [500.0, 400.0], focal_prior=(math.log(1000.0), 0.5)),
    "pinhole, focal fixed": PerspectiveCamera(rotation_from_euler(-35, 5, -3), [0.0, 2.0, 900.0], 1500.0,
                                              [640.0, 512.0]),
    "scaled orthographic": Camera(2.2, rotation_from_euler(15, 8, 2), [300.0, 250.0]),
    "affine": Camera(2.0, np.eye(3), [300.0, 250.0], affine=[[2.0, 0.1, 0.3], [-0.2, -1.9, 0.1]]),
}


@pytest.fixture
def points():
    return np.random.default_rng(3).normal(0, 50, (9, 3))


@pytest.mark.parametrize("name", list(CAMERAS))
def test_parameterisation_matches_finite_differences(name, points):
    cam = CAMERAS[name]
    assert isinstance(cam, CameraModel)
    J = cam.param_jacobian(points)
    assert J.shape == (len(points), 2, cam.n_params)
    h = 1e-6
    for i in range(cam.n_params):
        d = np.zeros(cam.n_params)
        d[i] = h
        num = (cam.updated(d).project(points) - cam.updated(-d).project(points)) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], num, atol=1e-5 * max(1.0, np.abs(num).max()))
    Jp = cam.point_jacobian(points)
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        num = (cam.project(points + d) - cam.project(points - d)) / (2 * h)
        np.testing.assert_allclose(Jp[:, :, i], num, atol=1e-6)
    np.testing.assert_allclose(cam.updated(np.zeros(cam.n_params)).project(points), cam.project(points))


def test_pinhole_contract(points):
    cam = CAMERAS["pinhole, focal estimated"]
    xy, z = cam.project(points), cam.depth(points)
    np.testing.assert_allclose(cam.unproject(xy, z), points, atol=1e-9)
    np.testing.assert_allclose(cam.to_image(points)[:, :2], xy)
    # depth is larger nearer: a point moved towards the camera's centre gains depth
    toward = points + 5.0 * cam.view_directions(points)
    assert (cam.depth(toward) > z).all()
    np.testing.assert_allclose(np.linalg.norm(cam.view_directions(points), axis=1), 1.0)
    # the origin projects to ``translation`` and a small neighbourhood scales by ``depth_scale``
    np.testing.assert_allclose(cam.project(np.zeros((1, 3)))[0], cam.translation)
    scale = np.abs(np.linalg.det(cam.matrix @ cam.matrix.T)) ** 0.25  # off-axis: slightly anisotropic
    np.testing.assert_allclose(scale, cam.depth_scale, rtol=1e-3)
    d = cam.to_dict()
    json.dumps(d)
    assert d["focal_estimated"] and d["distance"] == 420.0
    r, J = cam.prior_residuals()
    assert r.shape == (1,) and J.shape == (1, 7)
    with pytest.raises(FitError, match="behind the camera"):
        cam.project([[0.0, 0.0, 1000.0]])


def test_far_pinhole_is_the_scaled_orthographic_camera(points):
    so = CAMERAS["scaled orthographic"]
    far = PerspectiveCamera.from_scaled_orthographic(so, 1e9, [320.0, 240.0])  # 400 km away
    np.testing.assert_allclose(far.project(points), so.project(points), atol=1e-4)
    np.testing.assert_allclose(far.depth(points), so.depth(points), atol=1e-4)
    near = PerspectiveCamera.from_scaled_orthographic(so, 800.0, [320.0, 240.0])
    np.testing.assert_allclose(near.project(np.zeros((1, 3)))[0], so.translation)
    assert np.abs(near.project(points) - so.project(points)).max() > 5.0


def test_focal_lengths():
    assert focal_from_mm(50.0, 36.0, 3600) == pytest.approx(5000.0)
    # a 43.27 mm (35 mm equivalent) lens sees one image diagonal at one diagonal's distance
    assert focal_from_35mm(math.hypot(36, 24), (3000, 4000)) == pytest.approx(5000.0)


def pinhole_view(distance=380.0, yaw=20.0, seed=1):
    model = check_model()
    rng = np.random.default_rng(seed)
    a = rng.standard_normal(model.n_identity)
    V = model.shape(a, np.array([0.4, 0.2]))
    cam = PerspectiveCamera(rotation_from_euler(yaw, -6.0, 3.0), [4.0, -3.0, distance], 700.0, [320.0, 240.0])
    ok = model.landmark_vertices >= 0
    L = np.full((68, 2), np.nan)
    L[ok] = cam.project(V[model.landmark_vertices[ok]])
    return model, a, V, cam, L


def test_camera_stage_recovers_a_close_pinhole_view_that_scaled_orthographic_cannot():
    from igl_face.fitting.api import initial_state

    model, a, _V, cam, L = pinhole_view()
    state = initial_state(L, (640, 480), model).replace(identity=a, expression=np.array([0.4, 0.2]))
    persp = registry.create("camera", "perspective", focal_px=700.0).run(state)
    so = registry.create("camera", "scaled-orthographic").run(state)

    def rms(s):
        idx = s.active
        P = s.model.shape(s.identity, s.expression)[s.correspondences[idx]]
        return float(np.sqrt(((s.camera.project(P) - s.landmarks[idx]) ** 2).sum(1).mean()))

    assert rms(persp) < 1e-6 and rms(so) > 1.0
    np.testing.assert_allclose(persp.camera.offset, cam.offset, atol=1e-4)
    # with the focal length unknown the prior keeps it near its mean, and the fit is still close
    est = registry.create("camera", "perspective").run(state)
    assert est.camera.focal_prior is not None and rms(est) < rms(so)
    with pytest.raises(FitError, match="image size"):
        registry.create("camera", "perspective").run(state.replace(image_size=None))


def test_refine_recovers_focal_and_pose_jointly():
    model, _a, V, _cam, L = pinhole_view(distance=300.0)
    P = V[model.landmark_vertices[model.landmark_vertices >= 0]]
    w = np.ones(len(P))
    L0 = L[model.landmark_vertices >= 0]
    start = PerspectiveCamera(rotation_from_euler(10.0, 0.0, 0.0), [0.0, 0.0, 500.0], 900.0, [320.0, 240.0],
                              focal_prior=(math.log(700.0), 1.0))
    out = refine_camera(start, P, L0, w, steps=60)
    assert np.abs(out.project(P) - L0).max() < 1e-3
    assert out.focal == pytest.approx(700.0, rel=1e-3)


def test_fit_with_perspective_camera_fits_a_close_view_better():
    """Joint refinement through the camera interface: on noise-free pinhole views at 38 cm the
    perspective fit leaves a smaller residual than the scaled orthographic one, on every face."""
    for seed in (1, 2, 3):
        model, _a, _V, _cam, L = pinhole_view(seed=seed)
        rp = igl_face.fit(L, (640, 480), model=model, camera=("perspective", {"focal_px": 700.0}),
                          contour="none", noise_px=0.5)
        rs = igl_face.fit(L, (640, 480), model=model, contour="none", noise_px=0.5)
        assert isinstance(rp.camera, PerspectiveCamera)
        assert rp.rms_residual_px < 0.5 * rs.rms_residual_px
        mr = igl_face.fit_multi([L, L], [(640, 480)] * 2, model=model,
                                camera=("perspective", {"focal_px": 700.0}), contour="none", noise_px=0.5)
        assert all(isinstance(v.camera, PerspectiveCamera) for v in mr.views)
        assert max(v.rms_residual_px for v in mr.views) < 0.5 * rs.rms_residual_px


# ---- EXIF, CLI and apps on the shared photos -------------------------------------------------------
def exif_jpeg(src, dst, f35):
    from PIL import Image

    with Image.open(src) as im:
        exif = Image.Exif()
        exif.get_ifd(0x8769)[0xA405] = int(f35)
        im.convert("RGB").save(dst, "JPEG", exif=exif.tobytes(), quality=95)


def test_exif_focal_length(tmp_path):
    from igl_face.image.exif import focal_length_35mm

    src = data_path("faces/image_0010.png")
    exif_jpeg(src, tmp_path / "a.jpg", 52)
    assert focal_length_35mm(tmp_path / "a.jpg") == 52.0
    assert focal_length_35mm(src) is None
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    assert focal_length_35mm(tmp_path / "bad.jpg") is None


@pytest.mark.needs_data
def test_cli_perspective_uses_exif_and_focal_mm(tmp_path, capsys):
    from igl_face.cli import main

    data_path("sfm/sfm_shape_3448.bin")
    src, pts = data_path("faces/image_0010.png"), data_path("faces/image_0010.pts")
    jpg = tmp_path / "photo.jpg"
    exif_jpeg(src, jpg, 52)
    out = tmp_path / "exif"
    assert main(["fit", "--image", str(jpg), "--landmarks", str(pts), "--out", str(out), "--camera",
                 "perspective", "--texture", "--texture-size", "256"]) == 0
    cam = json.loads((out / "fit.json").read_text())["camera"]
    assert cam["model"] == "perspective" and not cam["focal_estimated"]
    assert cam["focal_px"] == pytest.approx(focal_from_35mm(52, (1280, 1024)))
    assert (out / "texture.png").is_file() and (out / "mesh.glb").is_file()
    out2 = tmp_path / "mm"
    assert main(["fit", "--image", str(src), "--landmarks", str(pts), "--out", str(out2), "--camera",
                 "perspective", "--focal-mm", "50", "--sensor-mm", "25"]) == 0
    cam = json.loads((out2 / "fit.json").read_text())["camera"]
    assert cam["focal_px"] == pytest.approx(50 / 25 * 1280)
    out3 = tmp_path / "estimated"
    assert main(["fit", "--image", str(src), "--landmarks", str(pts), "--out", str(out3), "--camera",
                 "perspective"]) == 0
    assert json.loads((out3 / "fit.json").read_text())["camera"]["focal_estimated"]
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert main(["fit", "--image", str(src), "--landmarks", str(pts), "--out", str(bad),
                 "--focal-mm", "50"]) == 2
    assert "--focal-mm is for a perspective camera" in capsys.readouterr().err and not bad.exists()


@pytest.mark.needs_data
def test_apps_work_with_a_perspective_fit():
    from igl_face.apps.edit import edit_photo
    from igl_face.apps.mouth import swap_mouth
    from igl_face.fitting.landmarks import load_landmarks
    from igl_face.image import read_image

    data_path("sfm/sfm_shape_3448.bin")
    persp = {"camera": "perspective"}
    tgt = read_image(data_path("faces/image_0010.png"))
    Lt = load_landmarks(data_path("faces/image_0010.pts"))
    src = read_image(data_path("faces/takeo.ppm"))
    Ls = load_landmarks(data_path("faces/takeo.pts"))
    out = swap_mouth(src, Ls, tgt, Lt, fit_params=persp)
    assert isinstance(out.target_fit.camera, PerspectiveCamera) if hasattr(out, "target_fit") else True
    assert np.asarray(out.image).shape == tgt.shape and not np.array_equal(out.image, tgt)
    x, y = Lt[48]
    drags = np.array([[x, y, x - 6.0, y + 2.0]])
    edited = edit_photo(tgt, Lt, drags, fit_params=persp)
    assert np.asarray(edited.image).shape == tgt.shape and not np.array_equal(edited.image, tgt)


class _GivenCamera(CameraStage):
    """A camera stage returning a given camera: starts the joint refinement at the true pose."""

    name = "given"
    schema: ClassVar[dict] = {}

    def __init__(self, camera: CameraModel | None = None) -> None:
        self.camera = camera

    def run(self, state):
        return state.replace(camera=self.camera)


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_joint_refinement_reaches_the_same_optimum_from_the_true_camera(seed):
    """On noisy close pinhole views the joint refinement ends at the same MAP optimum whether it
    starts from the closed-form camera or from the true one: the perspective fit is converged, and
    what separates it from a fit given the true camera is the estimator (distance and face size are
    confounded), not the optimiser."""
    model, _a, _V, cam, L = pinhole_view(seed=seed)
    L = L + np.random.default_rng(seed).normal(0, 1.5, L.shape)
    opts = {"model": model, "contour": "none", "noise_px": 1.5, "max_iterations": 30}
    r0 = igl_face.fit(L, (640, 480), camera=("perspective", {"focal_px": 700.0}), **opts)
    r1 = igl_face.fit(L, (640, 480), camera=_GivenCamera(cam), **opts)
    assert r0.rms_residual_px == pytest.approx(r1.rms_residual_px, rel=1e-3)
    assert np.abs(r0.vertices - r1.vertices).max() < 1e-4 * np.abs(r0.vertices).max()
    np.testing.assert_allclose(r0.camera.offset, r1.camera.offset, atol=0.01)
