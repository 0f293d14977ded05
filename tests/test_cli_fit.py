"""igl-face fit / fit-multi on the shared photos: outputs, contents, refusals."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import data_path

from igl_face.cli import main
from igl_face.image import read_image
from igl_face.mesh import load_mesh

pytestmark = pytest.mark.needs_data


@pytest.fixture
def photo():
    data_path("sfm/sfm_shape_3448.bin")
    return data_path("faces/image_0010.png"), data_path("faces/image_0010.pts")


def test_fit_writes_mesh_json_overlay(photo, tmp_path, capsys):
    img, pts = photo
    out = tmp_path / "out"
    assert main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(out),
                 "--contour", "convex-hull"]) == 0
    mesh = load_mesh(out / "mesh.obj")
    assert mesh.n_vertices == 3448
    d = json.loads((out / "fit.json").read_text())
    assert d["stages"]["contour"]["name"] == "convex-hull"
    assert len(d["identity"]) == 63 and set(d["expression"]) >= {"happiness", "surprise"}
    assert len(d["residuals"]) == 68 and d["timings"]["total"] > 0 and d["iterations"] >= 1
    R = np.array(d["camera"]["rotation"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    ov = read_image(out / "overlay.png")
    src = read_image(img)
    # cropped to the face (1280x1024 photo), a readable size, drawn on
    assert max(ov.shape[:2]) <= 1024 and ov.shape[0] * ov.shape[1] < 0.6 * src.shape[0] * src.shape[1]
    assert (out / "overlay.png").stat().st_size < 1_000_000
    assert "converged" in capsys.readouterr().out


def test_fit_multi(tmp_path):
    data_path("sfm/sfm_shape_3448.bin")
    a_img, a_pts = data_path("faces/einstein.jpg"), data_path("faces/einstein.pts")
    b_img, b_pts = data_path("faces/takeo.ppm"), data_path("faces/takeo.pts")
    out = tmp_path / "multi"
    assert main(["fit-multi", "--image", str(a_img), "--landmarks", str(a_pts), "--image", str(b_img),
                 "--landmarks", str(b_pts), "--out", str(out), "--refine", "none"]) == 0
    d = json.loads((out / "fit.json").read_text())
    assert len(d["views"]) == 2 and len(d["identity"]) == 63
    for k in range(2):
        assert (out / f"mesh_{k}.obj").exists() and (out / f"overlay_{k}.png").exists()
    assert load_mesh(out / "mesh.obj").n_vertices == 3448


def test_refuses_to_overwrite_inputs_and_reports_bad_files(photo, tmp_path, capsys):
    img, pts = photo
    shutil.copy(img, tmp_path / "overlay.png")
    shutil.copy(pts, tmp_path / "face.pts")
    before = (tmp_path / "overlay.png").read_bytes()
    rc = main(["fit", "--image", str(tmp_path / "overlay.png"), "--landmarks", str(tmp_path / "face.pts"),
               "--out", str(tmp_path)])
    assert rc == 2 and "holds the input" in capsys.readouterr().err  # the photo's own folder
    assert (tmp_path / "overlay.png").read_bytes() == before
    assert not (tmp_path / "fit.json").exists()
    bad = tmp_path / "bad.pts"
    bad.write_text("version: 1\nn_points: 68\n{\n1 2\n}\n")
    rc = main(["fit", "--image", str(img), "--landmarks", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.pts" in err and "Traceback" not in err
    rc = main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(tmp_path / "o"),
               "--contour", "hull"])
    assert rc == 2 and "contour" in capsys.readouterr().err


def test_a_fitted_face_goes_into_face_ik_from_the_command_line(photo, tmp_path, capsys):
    from igl_face.fitting.model_io import load_model

    img, pts = photo
    out = tmp_path / "fit"
    assert main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(out)]) == 0
    d = json.loads((out / "fit.json").read_text())
    assert d["format"] == "igl-face-fit" and d["version"] == 1 and "non-commercial" in d["model_licence"]
    corner = int(load_model("sfm").landmark_vertices[48])
    V = load_mesh(out / "mesh.obj").V
    handles = tmp_path / "h.json"
    target = (V[corner] + [0, 3, 0]).tolist()
    handles.write_text(json.dumps({"handles": [{"vertex": corner, "target": target}]}))
    for source in (out / "fit.json", out / "mesh.obj"):
        res = tmp_path / f"ik-{source.suffix[1:]}.obj"
        assert main(["deform", str(source), "--method", "face-ik", "--handles", str(handles),
                     "--out", str(res)]) == 0, capsys.readouterr().err
        moved = load_mesh(res).V
        assert np.linalg.norm(moved[corner] - (V[corner] + [0, 3, 0])) < 0.5
    d["version"] = 99
    (tmp_path / "bad.json").write_text(json.dumps(d))
    assert main(["deform", str(tmp_path / "bad.json"), "--method", "face-ik", "--handles", str(handles),
                 "--out", str(tmp_path / "x.obj")]) == 2
    assert "version 99 is not supported" in capsys.readouterr().err


def test_fit_full_overlay_is_the_whole_photo(photo, tmp_path):
    img, pts = photo
    out = tmp_path / "out"
    assert main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(out), "--full",
                 "--refine", "none"]) == 0
    ov, src = read_image(out / "overlay.png"), read_image(img)
    assert ov.shape[1] / ov.shape[0] == pytest.approx(src.shape[1] / src.shape[0], rel=0.01)
