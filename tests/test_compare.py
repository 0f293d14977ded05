"""The method comparison: every deformer on one case, the report files, skipped methods."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import data_path
from matplotlib.image import imread
from test_deform_face_ik import toy_model

from igl_face import DeformError, Handles, IglFaceError, Mesh, PluginError, registry
from igl_face.deform import Deformer, PreparedDeformation
from igl_face.deform.arap import arap_energy
from igl_face.deform.compare import (
    METRICS,
    compare,
    libigl_setup,
    model_face_setup,
    write_report,
)
from igl_face.deform.metrics import max_displacement
from igl_face.deform.render import figure_size


@pytest.fixture
def face_case():
    model = toy_model()
    mesh = model.mesh()
    handles = Handles.at_rest(mesh.V, [0, 6, 24, 42, 48], groups=[0, 0, 1, 0, 0])
    return mesh, handles.translated({1: (0.0, 0.0, 8.0)})


class Refuses(Deformer):
    """A deformer that cannot apply to anything."""

    name = "test-refuses"

    def prepare(self, mesh, handles):
        raise DeformError("test-refuses never applies")


class Broken(Deformer):
    """A deformer that crashes in solve."""

    name = "test-broken"

    def prepare(self, mesh, handles):
        class P(PreparedDeformation):
            def solve(self, targets, initial=None):
                raise RuntimeError("boom")

        p = P()
        p.mesh, p.handles = mesh, handles
        return p


@pytest.fixture
def extra_plugins():
    for cls in (Refuses, Broken):
        registry.register(cls)
    yield
    for cls in (Refuses, Broken):
        registry.unregister("deformer", cls.name)


def test_every_registered_method_runs_or_is_skipped_with_reason(face_case, extra_plugins):
    mesh, handles = face_case
    report = compare(mesh, handles)
    assert set(report.results) | set(report.skipped) | set(report.failed) == set(registry.names("deformer"))
    assert report.skipped["test-refuses"] == "test-refuses never applies"
    assert report.failed["test-broken"] == "RuntimeError in solve: boom"
    assert "test-broken" not in report.verdict()["ranking"]
    assert "face-ik" in report.results
    for name, r in report.results.items():
        assert set(METRICS) <= set(r.metrics), name
        err = np.linalg.norm(handles.points(r.V) - handles.targets, axis=1).max()
        assert r.metrics["handle_error"] == pytest.approx(err, abs=1e-12)
        assert r.metrics["handle_error_relative"] == pytest.approx(err / mesh.bbox_diagonal, abs=1e-15)
        assert r.metrics["arap_energy"] == pytest.approx(arap_energy(mesh.V, r.V, mesh.F))
        assert r.metrics["max_displacement"] == pytest.approx(max_displacement(mesh.V, r.V))
        assert r.metrics["prepare_seconds"] > 0 and r.metrics["solve_seconds"] > 0
        if "approximate_handles" not in r.capabilities:
            assert r.metrics["handle_error_relative"] <= 1e-9, name


def test_needs_model_is_skipped_on_a_plain_mesh(face_case):
    mesh, handles = face_case
    plain = Mesh(mesh.V, mesh.F)
    report = compare(plain, handles)
    assert "face-ik" in report.skipped
    assert "morphable-model instance" in report.skipped["face-ik"]


def test_methods_and_params_are_passed(face_case):
    mesh, handles = face_case
    report = compare(mesh, handles, methods=["face-ik"], params={"face-ik": {"sigma": 1e-6}})
    assert list(report.results) == ["face-ik"]
    assert report.results["face-ik"].params["sigma"] == 1e-6
    with pytest.raises(PluginError):
        compare(mesh, handles, methods=["no-such-method"])
    with pytest.raises(PluginError):
        compare(mesh, handles, methods=["face-ik"], params={"arap": {"iterations": 3}})


def test_write_report_files(face_case, extra_plugins, tmp_path):
    mesh, handles = face_case
    report = compare(mesh, handles, case="toy face")
    out = tmp_path / "new" / "folder"
    paths = write_report(report, out)
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "report.md", "report.png"]
    doc = json.loads(paths["report.json"].read_text())
    assert set(doc["methods"]) == set(report.results)
    for name, entry in doc["methods"].items():
        for key in METRICS:
            assert isinstance(entry[key], float), (name, key)
    assert doc["methods"]["face-ik"]["info"]["expression"] == pytest.approx(
        report.results["face-ik"].info["expression"].tolist())
    assert doc["skipped"] == report.skipped and all(doc["skipped"].values())
    md = paths["report.md"].read_text()
    for name in report.results:
        assert f"| `{name}` |" in md
    assert "test-refuses never applies" in md
    assert "test-broken" in md and "RuntimeError in solve: boom" in md
    img = imread(paths["report.png"])
    n_panels = 1 + len(report.results)  # skipped and crashed methods are named in the caption
    caption = 2 + len(report.skipped) + len(report.all_failed)
    w, h = figure_size(n_panels, n_views=2, caption_lines=caption)
    assert img.shape[:2] == (h, w)
    rest = img[int(0.05 * h):int(0.4 * h), : w // min(n_panels, 5), :3]
    assert rest.std() > 0.05, "the rest panel is blank"


def test_write_report_refuses_files_and_inputs(face_case, tmp_path):
    mesh, handles = face_case
    report = compare(mesh, handles, methods=["face-ik"])
    a_file = tmp_path / "mesh.obj"
    a_file.write_text("not a folder")
    with pytest.raises(IglFaceError, match="existing file"):
        write_report(report, a_file)
    assert a_file.read_text() == "not a folder"
    (tmp_path / "out").mkdir()
    precious = tmp_path / "out" / "report.md"
    precious.write_text("input")
    with pytest.raises(IglFaceError, match="is an input"):
        write_report(report, tmp_path / "out", inputs=[precious])
    assert precious.read_text() == "input"
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["report.md"]


def test_large_meshes_are_decimated_for_the_picture_only(tmp_path):
    from igl_face.deform.render import decimation, draw_meshes

    model = toy_model()
    mesh = model.mesh()
    coarse = decimation(mesh.V, mesh.F, 40)
    assert coarse is not None and len(coarse[0]) <= 40 and coarse[1].shape == (mesh.n_vertices,)
    assert decimation(mesh.V, mesh.F, 10_000) is None
    V = mesh.V + 1.0
    size = draw_meshes(tmp_path / "x.png", mesh.V, mesh.F, [("moved", V, "")], max_faces=40)
    assert imread(tmp_path / "x.png").shape[:2] == size[::-1]


def test_model_face_setup_on_a_toy_model():
    model = toy_model()
    lm = np.full(68, -1)
    lm[[30, 36, 45, 19, 24, 48, 54, 51, 57, 8]] = np.arange(10) * 4
    from dataclasses import replace

    model = replace(model, landmark_vertices=lm)
    mesh, handles = model_face_setup(model)
    assert mesh.instance is not None and handles.k == 10
    assert np.abs(handles.targets - mesh.V[handles.indices]).max() > 0


@pytest.mark.parametrize("name", ["knight", "bust"])
def test_libigl_setups(name, tmp_path):
    data_path(f"meshes/{'decimated-knight.off' if name == 'knight' else 'decimated-max.obj'}")
    mesh, handles = libigl_setup(name)
    report = compare(mesh, handles, methods=[n for n in registry.names("deformer") if n != "arap"])
    assert "face-ik" in report.skipped
    assert report.results, "no method applied to a libigl tutorial case"
    for r in report.results.values():
        assert r.metrics["handle_error_relative"] <= 1e-9
    paths = write_report(report, tmp_path)
    assert all(os.path.getsize(p) > 0 for p in paths.values())


def test_sfm_model_face(tmp_path):
    data_path("sfm/sfm_shape_3448.bin")
    mesh, handles = model_face_setup("sfm")
    report = compare(mesh, handles, methods=["face-ik", "biharmonic"])
    ik = report.results["face-ik"]
    assert ik.metrics["handle_error_relative"] < 0.02
    assert (ik.info["expression"] >= 0).all()
    write_report(report, tmp_path)
    assert json.loads((tmp_path / "report.json").read_text())["mesh"]["model_instance"] is True


def test_package_level_compare_is_the_function(face_case):
    import igl_face
    import igl_face.deform.compare  # importing the module must not shadow the package's function

    mesh, handles = face_case
    report = igl_face.compare(mesh, handles, methods=["face-ik"])
    assert list(report.results) == ["face-ik"]
