"""The comparison decides: a verdict among methods that meet their handles, failed methods
flagged (a third-party "translate-all" that wins ARAP energy by missing its handles), variants of
one method, per-face distortion pictures in two upright views, saved meshes."""

from __future__ import annotations

import json
from typing import ClassVar

import numpy as np
import pytest
from matplotlib.image import imread

from igl_face import Handles, PluginError, load_mesh, registry
from igl_face.cli import main
from igl_face.deform import Deformer, PreparedDeformation
from igl_face.deform.compare import RANK_BY, compare, parse_method, parse_method_list, write_report
from igl_face.deform.render import axis_camera, draw_meshes, upright_cameras
from igl_face.mesh.samples import samples_dir
from igl_face.plugin import Param


class TranslateAll(Deformer):
    """A third-party-style deformer that moves the whole mesh by the mean handle drag."""

    name = "test-translate-all"
    schema: ClassVar[dict[str, Param]] = {}

    def prepare(self, mesh, handles):
        class P(PreparedDeformation):
            def solve(self, targets, initial=None):
                shift = (np.asarray(targets) - handles.points(mesh.V)).mean(axis=0)
                return mesh.V + shift

        p = P()
        p.mesh, p.handles = mesh, handles
        return p


@pytest.fixture
def translate_all():
    registry.register(TranslateAll)
    yield TranslateAll.name
    registry.unregister("deformer", TranslateAll.name)


def bar_case():
    d = samples_dir()
    mesh = load_mesh(d / "bar.obj")
    return mesh, Handles.load(d / "bar-handles.json", mesh.V, mesh.F)


def test_translate_all_is_failed_and_never_ranked_first(translate_all):
    mesh, handles = bar_case()
    report = compare(mesh, handles, methods=["arap", "laplacian", "biharmonic", translate_all])
    r = report.results[translate_all]
    # it "wins" on ARAP energy (a rigid motion) while missing its handles by far
    assert r.metrics["arap_energy"] < 1e-20 < min(report.results[m].metrics["arap_energy"]
                                                  for m in ("arap", "laplacian", "biharmonic"))
    assert r.metrics["handle_error_relative"] > 0.05
    assert r.status == "failed" and "misses its handles" in r.failure
    assert translate_all in report.all_failed
    for key in RANK_BY:
        v = report.verdict(key)
        assert translate_all not in v["ranking"] and translate_all in v["not_ranked"], key
        assert set(v["ranking"]) == {"arap", "laplacian", "biharmonic"}
        assert all(translate_all not in best for best in v["best"].values())


def test_verdict_ranks_by_the_criterion_and_marks_the_best(tmp_path):
    mesh, handles = bar_case()
    report = compare(mesh, handles, methods=["arap@iterations=200", "laplacian", "biharmonic"])
    v = report.verdict()
    assert v["rank_by"] == "angle" and v["better"] == "lower is better"
    values = [report.results[n].metrics["angle_distortion"] for n in v["ranking"]]
    assert values == sorted(values)
    # converged ARAP minimises its own energy: ranked by it, it comes first
    assert report.verdict("arap-energy")["ranking"][0] == "arap@iterations=200"
    assert report.verdict("arap-energy")["best"]["arap_energy"] == ["arap@iterations=200"]
    # hard handles met to rounding are shown as 0
    for n in report.results:
        assert report.results[n].metrics["handle_error"] < 1e-9
        assert report.shown_value(n, "handle_error") == 0.0
    md = report.to_markdown()
    assert "Ranked by **angle distortion (deg)**" in md and "lower is better" in md
    assert "angle distortion (deg) ↓" in md and "area change →0" in md
    best = v["best"]["angle_distortion"][0]
    row = next(line for line in md.splitlines() if line.startswith(f"| `{best}` |"))
    assert "**" in row
    with pytest.raises(Exception, match="rank by"):
        report.verdict("beauty")


def test_face_ik_is_judged_against_its_declared_tolerance():
    from test_deform_face_ik import toy_model

    mesh = toy_model().mesh()
    handles = Handles.at_rest(mesh.V, [0, 6, 24, 42, 48]).translated({0: (0.0, 0.0, 1.0)})
    ik = registry.create("deformer", "face-ik")
    assert ik.handle_tolerance(mesh) == pytest.approx(max(3.0, 0.025 * mesh.bbox_diagonal))
    arap = registry.create("deformer", "arap")
    assert arap.handle_tolerance(mesh) == pytest.approx(1e-6 * mesh.bbox_diagonal)
    report = compare(mesh, handles, methods=["face-ik", "face-ik@sigma=1e-9"])
    r = report.results["face-ik"]
    assert r.status == "approximate" and r.tolerance == pytest.approx(ik.handle_tolerance(mesh))
    assert "face-ik" in report.verdict()["ranking"]
    assert "approximate handles" in report.to_markdown()


def test_variants_of_one_method():
    specs = parse_method_list("arap,arap@iterations=50,laplacian@rotations=blend")
    assert [s.label for s in specs] == ["arap", "arap@iterations=50", "laplacian@rotations=blend"]
    assert specs[1].params == {"iterations": 50}  # read by the schema: an int
    s = parse_method("arap@iterations=50,energy=elements")
    assert s.params == {"iterations": 50, "energy": "elements"}
    with pytest.raises(PluginError, match="--method"):
        parse_method_list("arap@iterations=50,energy=elements")
    with pytest.raises(PluginError, match="iterations"):
        parse_method("arap@iterations=many")
    with pytest.raises(PluginError, match="no parameter"):
        parse_method("arap@speed=3")
    mesh, handles = bar_case()
    with pytest.raises(PluginError, match="twice"):
        compare(mesh, handles, methods=["arap", "arap"])
    report = compare(mesh, handles, methods=["arap@iterations=1", "arap@iterations=30"], timing=False)
    a, b = report.results["arap@iterations=1"], report.results["arap@iterations=30"]
    assert a.params["iterations"] == 1 and b.params["iterations"] == 30
    assert b.metrics["arap_energy"] < a.metrics["arap_energy"]


def test_report_pictures_colour_by_distortion_in_two_views(tmp_path, translate_all):
    mesh, handles = bar_case()
    report = compare(mesh, handles, methods=["arap", "biharmonic", translate_all, "face-ik"])
    assert "face-ik" in report.skipped
    pics = {}
    for colour in ("displacement", "angle", "arap", "area"):
        out = tmp_path / colour
        write_report(report, out, colour=colour, save_meshes=colour == "angle")
        pics[colour] = imread(out / "report.png")[..., :3]
        doc = json.loads((out / "report.json").read_text())
        assert doc["picture"]["colour"] == colour and len(doc["picture"]["views"]) == 2
    # each colouring draws different pictures of the same results
    assert all(np.abs(pics[c] - pics["displacement"]).mean() > 1e-3 for c in ("angle", "arap", "area"))
    out = tmp_path / "angle"
    doc = json.loads((out / "report.json").read_text())
    assert doc["verdict"]["ranking"][0] in ("arap", "biharmonic")
    assert doc["methods"]["arap"]["params"]["iterations"] == registry.create("deformer", "arap").iterations
    assert doc["timing"]["statistic"] == "median" and "not counted" in doc["timing"]["warm_up"]
    assert doc["skipped"]["face-ik"] and doc["failed"][translate_all]
    for label in ("arap", "biharmonic", translate_all):
        saved = load_mesh(out / doc["meshes"][label])
        assert np.abs(saved.V - report.results[label].V).max() < 1e-5 * mesh.bbox_diagonal
    md = (out / "report.md").read_text()
    assert "## Parameters" in md and "iterations=" in md and "face-ik" in md


def test_upright_views():
    # an open surface, y up, facing -z: seen from -z; facing +z: from +z; the side from +x
    u, v = np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1.4, 1.4, 11), indexing="ij")
    V = np.c_[u.ravel(), v.ravel(), 0.5 * np.cos(u.ravel())]
    idx = np.arange(99).reshape(9, 11)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    front, side = upright_cameras(V, F)
    facing = np.sign(np.cross(V[F[0, 1]] - V[F[0, 0]], V[F[0, 2]] - V[F[0, 0]])[2])
    assert front.up.tolist() == [0, 1, 0] and front.toward[2] == facing
    assert side.toward.tolist() == [1, 0, 0]
    front2, _ = upright_cameras(V, F[:, ::-1])
    assert front2.toward[2] == -facing
    # a sheet in the xz plane: up is +z
    flat = np.c_[V[:, 0], 0 * V[:, 0], V[:, 1]]
    assert upright_cameras(flat, F)[0].up.tolist() == [0, 0, 1]


def test_shared_face_scan_is_drawn_upright(tmp_path):
    from conftest import data_path

    mesh = load_mesh(data_path("meshes/face.obj"))
    front, side = upright_cameras(mesh.V, mesh.F)
    assert front.up.tolist() == [0, 1, 0] and front.toward.tolist() == [0, 0, 1]
    # drawn from the front, the head is taller than wide on screen (not lying on its side)
    P = front.project(mesh.V)[0]
    ext = P.max(axis=0) - P.min(axis=0)
    assert ext[1] > 1.2 * ext[0]
    size = draw_meshes(tmp_path / "f.png", mesh.V, mesh.F, [("same", mesh.V, "")], cameras=[front, side],
                       max_faces=2000)
    assert imread(tmp_path / "f.png").shape[:2] == size[::-1]
    assert axis_camera("+z").up.tolist() == [0, 1, 0]


def test_cli_compare_flags_the_broken_method_and_exits_1(tmp_path, translate_all, capsys):
    d = samples_dir()
    out = tmp_path / "r"
    rc = main(["compare", str(d / "bar.obj"), "--handles", str(d / "bar-handles.json"), "--out", str(out),
               "--methods", f"arap,arap@iterations=50,laplacian@rotations=blend,{translate_all}",
               "--method", "arap@iterations=5,energy=elements", "--save-meshes", "--colour", "arap"])
    assert rc == 1
    err = capsys.readouterr().err
    assert f"{translate_all}: FAILED: misses its handles" in err
    doc = json.loads((out / "report.json").read_text())
    assert set(doc["methods"]) == {"arap", "arap@iterations=50", "laplacian@rotations=blend", translate_all,
                                   "arap@iterations=5,energy=elements"}
    assert doc["methods"]["arap@iterations=5,energy=elements"]["params"]["energy"] == "elements"
    assert doc["verdict"]["ranking"] and translate_all not in doc["verdict"]["ranking"]
    assert len(list((out / "meshes").glob("*.obj"))) == 5
    # a bad parameter is refused before any work: exit 2, nothing written
    out2 = tmp_path / "r2"
    rc = main(["compare", str(d / "bar.obj"), "--handles", str(d / "bar-handles.json"), "--out", str(out2),
               "--methods", "arap,arap@iterations=-4"])
    assert rc == 2 and not out2.exists()
    assert "iterations" in capsys.readouterr().err
