"""``igl-face deform`` and ``igl-face compare`` from the command line (in process)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import data_path
from test_deform_face_ik import toy_model

from igl_face import Handles, load_mesh, save_mesh
from igl_face.cli import main
from igl_face.deform.handles_io import write as write_handles
from igl_face.fitting.model_io import save_model_npz


@pytest.fixture
def case(tmp_path):
    model = toy_model()
    mesh = model.mesh()
    mesh_path = tmp_path / "grid.obj"
    save_mesh(mesh, mesh_path)
    rest = load_mesh(mesh_path)
    handles = Handles.at_rest(rest.V, [0, 6, 24, 42, 48])
    t = np.array(handles.targets)
    t[2] += [0.0, 0.0, 5.0]
    handles_path = tmp_path / "drag.json"
    write_handles(handles_path, handles.with_targets(t))
    npz = tmp_path / "toy.npz"
    save_model_npz(model, npz)
    return tmp_path, mesh_path, handles_path, t, npz


def test_deform_meets_handles(case, capsys):
    tmp, mesh_path, handles_path, t, _ = case
    out = tmp / "out.obj"
    assert main(["deform", str(mesh_path), "--method", "biharmonic", "--handles", str(handles_path),
                 "--out", str(out)]) == 0
    V = load_mesh(out).V
    idx = [0, 6, 24, 42, 48]
    # OBJ keeps about 1e-9 relative precision; the handles are met up to that
    assert np.abs(V[idx] - t).max() < 1e-6
    assert "largest handle error" in capsys.readouterr().out


def test_deform_with_params_and_moves(case):
    tmp, mesh_path, handles_path, t, _ = case
    out = tmp / "out.off"
    assert main(["deform", str(mesh_path), "--method", "laplacian", "--handles", str(handles_path),
                 "--out", str(out), "--move", "0=0,0,1"]) == 0
    assert np.abs(load_mesh(out).V[[0, 6]] - (t[[0, 1]] + [0, 0, 1])).max() < 1e-6


def test_face_ik_on_a_model_reports_coefficients(case, capsys):
    tmp, _, handles_path, _, npz = case
    out, info = tmp / "face.obj", tmp / "face.json"
    assert main(["deform", f"model:{npz}", "--method", "face-ik", "--handles", str(handles_path),
                 "--out", str(out), "--info", str(info), "--param", "sigma=0.1"]) == 0
    doc = json.loads(info.read_text())
    assert doc["params"]["sigma"] == 0.1 and len(doc["info"]["identity"]) == 8
    assert len(doc["info"]["expression"]) == 4 and min(doc["info"]["expression"]) >= 0
    assert "identity coefficients:" in capsys.readouterr().out
    model = toy_model()
    V = model.shape(np.array(doc["info"]["identity"]), np.array(doc["info"]["expression"]))
    assert np.abs(load_mesh(out).V - V).max() < 1e-6


def test_face_ik_on_a_plain_mesh_says_so(case, capsys):
    tmp, mesh_path, handles_path, _, _ = case
    out = tmp / "o.obj"
    assert main(["deform", str(mesh_path), "--method", "face-ik", "--handles", str(handles_path),
                 "--out", str(out)]) == 2
    assert "morphable-model instance" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--method", "no-such"], "no deformer plugin named"),
        (["--method", "biharmonic", "--param", "nonsense"], "NAME=VALUE"),
        (["--method", "biharmonic", "--param", "bogus=1"], "no parameter"),
        (["--method", "biharmonic", "--move", "0=1,2"], "GROUP=DX,DY,DZ"),
    ],
)
def test_deform_errors_are_one_line(case, capsys, extra, message):
    tmp, mesh_path, handles_path, _, _ = case
    rc = main(["deform", str(mesh_path), "--handles", str(handles_path), "--out", str(tmp / "o.obj"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err


def test_deform_refuses_to_overwrite_inputs(case, capsys):
    tmp, mesh_path, handles_path, _, _ = case
    before = mesh_path.read_bytes()
    rc = main(["deform", str(mesh_path), "--method", "biharmonic", "--handles", str(handles_path),
               "--out", str(mesh_path)])
    assert rc == 2 and "input" in capsys.readouterr().err
    assert mesh_path.read_bytes() == before
    rc = main(["deform", str(mesh_path), "--method", "biharmonic", "--handles", str(handles_path),
               "--out", str(tmp / "x.obj"), "--info", str(handles_path)])
    assert rc == 2


def test_missing_files_are_named(case, capsys):
    tmp, mesh_path, handles_path, _, _ = case
    assert main(["deform", str(tmp / "nope.obj"), "--method", "biharmonic", "--handles", str(handles_path),
                 "--out", str(tmp / "o.obj")]) == 2
    assert "nope.obj" in capsys.readouterr().err
    assert main(["deform", str(mesh_path), "--method", "biharmonic", "--out", str(tmp / "o.obj")]) == 2
    assert "--handles" in capsys.readouterr().err


def test_compare_writes_three_files(case, capsys):
    tmp, _, handles_path, _, npz = case
    out = tmp / "report"
    assert main(["compare", f"model:{npz}", "--handles", str(handles_path), "--out", str(out),
                 "--methods", "face-ik,biharmonic", "--param", "face-ik.sigma=0.5", "--view=-z"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "report.md", "report.png"]
    doc = json.loads((out / "report.json").read_text())
    assert set(doc["methods"]) == {"face-ik", "biharmonic"}
    assert doc["methods"]["face-ik"]["params"]["sigma"] == 0.5


def test_compare_refuses_a_file_as_folder(case, capsys):
    tmp, mesh_path, handles_path, _, _ = case
    before = mesh_path.read_bytes()
    rc = main(["compare", str(mesh_path), "--handles", str(handles_path), "--out", str(mesh_path)])
    assert rc == 2 and mesh_path.read_bytes() == before
    rc = main(["compare", str(mesh_path), "--handles", str(handles_path), "--out", str(tmp / "r"),
               "--param", "sigma=1"])
    assert rc == 2 and "OWNER.NAME=VALUE" in capsys.readouterr().err
    rc = main(["compare", str(mesh_path), "--handles", str(handles_path), "--out", str(tmp / "r"),
               "--view", "sideways"])
    assert rc == 2 and "+x, -x" in capsys.readouterr().err and not (tmp / "r").exists()


def test_compare_libigl_knight(tmp_path):
    data_path("meshes/decimated-knight.off")
    out = tmp_path / "knight"
    assert main(["compare", "libigl:knight", "--out", str(out), "--methods", "biharmonic,face-ik"]) == 0
    doc = json.loads((out / "report.json").read_text())
    assert "face-ik" in doc["skipped"] and doc["methods"]["biharmonic"]["handle_error_relative"] < 1e-9
