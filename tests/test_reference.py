"""Regression references as a public tool: write, check, fail naming the method and the distance
(CLI, Python helper, pytest plugin)."""

from __future__ import annotations

import json
import re
from typing import ClassVar

import numpy as np
import pytest

from igl_face import Handles, IglFaceError, load_mesh, registry
from igl_face.cli import main
from igl_face.deform import Deformer, PreparedDeformation
from igl_face.deform.compare import compare
from igl_face.deform.reference import (
    REFERENCE_FORMAT,
    check_reference,
    decode_vertices,
    encode_vertices,
    load_reference,
    write_reference,
)
from igl_face.mesh.samples import samples_dir
from igl_face.plugin import Param
from igl_face.testing import assert_matches_reference

pytest_plugins = ["pytester"]


class Nudged(Deformer):
    """A toy deformer: the handle vertices moved to their targets, the last vertex by ``nudge``."""

    name = "test-nudged"
    schema: ClassVar[dict[str, Param]] = {}
    nudge = np.zeros(3)  # changed by the tests to simulate a regression

    def prepare(self, mesh, handles):
        class P(PreparedDeformation):
            def solve(self, targets, initial=None):
                V = mesh.V.copy()
                V[handles.vertex_ids[:, 0]] = targets
                V[-1] += Nudged.nudge
                return V

        p = P()
        p.mesh, p.handles = mesh, handles
        return p


@pytest.fixture
def nudged():
    registry.register(Nudged)
    Nudged.nudge = np.zeros(3)
    yield Nudged.name
    registry.unregister("deformer", Nudged.name)


def bar():
    d = samples_dir()
    return d / "bar.obj", d / "bar-handles.json"


def test_vertices_round_trip_to_storage_precision():
    mesh = load_mesh(bar()[0])
    V = mesh.V * 1.1 + 1000.0  # far from the origin: still stored to ~1e-7 of the diagonal
    W = decode_vertices(encode_vertices(V, mesh.V), mesh.V)
    assert np.abs(W - V).max() < 2e-7 * 1.2 * np.linalg.norm(V.max(0) - mesh.V.min(0))


def test_cli_write_then_check_passes_and_a_change_of_1e_5_fails(tmp_path, capsys):
    mesh_p, h_p = bar()
    ref = tmp_path / "ref.json"
    methods = "arap,arap@iterations=50,laplacian,biharmonic"
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--methods", methods,
                 "--write-reference", str(ref)]) == 0
    doc = json.loads(ref.read_text())
    assert doc["format"] == REFERENCE_FORMAT and doc["version"] == 1
    assert doc["versions"]["libigl"] and doc["versions"]["numpy"]
    assert set(doc["methods"]) == {"arap", "arap@iterations=50", "laplacian", "biharmonic"}
    assert doc["methods"]["arap@iterations=50"]["params"]["iterations"] == 50
    capsys.readouterr()
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--check", str(ref)]) == 0
    assert "4 of 4 methods match" in capsys.readouterr().out
    # one vertex of one method moved by 1e-5 of the diagonal
    mesh = load_mesh(mesh_p)
    W = decode_vertices(doc["methods"]["laplacian"]["vertices"], mesh.V)
    W[7, 1] += 1e-5 * mesh.bbox_diagonal
    doc["methods"]["laplacian"]["vertices"] = encode_vertices(W, mesh.V)
    changed = tmp_path / "changed.json"
    changed.write_text(json.dumps(doc))
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--check", str(changed)]) == 1
    cap = capsys.readouterr()
    assert "laplacian: moved by 1e-05 of the diagonal at vertex 7" in cap.err
    assert "1 moved or changed: laplacian" in cap.out
    assert "arap" not in cap.err
    # a looser tolerance accepts it
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--check", str(changed),
                 "--tolerance", "2e-5"]) == 0


def test_check_refuses_another_mesh_and_other_files(tmp_path, capsys):
    mesh_p, h_p = bar()
    ref = tmp_path / "ref.json"
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--methods", "laplacian",
                 "--write-reference", str(ref)]) == 0
    d = samples_dir()
    rc = main(["compare", str(d / "plane.obj"), "--handles", str(d / "plane-handles.json"),
               "--check", str(ref)])
    assert rc == 2 and "was written for a mesh of" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "something-else"}))
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--check", str(bad)]) == 2
    assert "not an igl-face compare reference" in capsys.readouterr().err
    doc = json.loads(ref.read_text())
    doc["version"] = 99
    bad.write_text(json.dumps(doc))
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--check", str(bad)]) == 2
    assert "version 99" in capsys.readouterr().err
    # never over an input
    assert main(["compare", str(mesh_p), "--handles", str(h_p), "--write-reference", str(h_p)]) == 2
    assert json.loads(h_p.read_text())


def test_status_changes_are_regressions(tmp_path, nudged):
    mesh_p, h_p = bar()
    mesh = load_mesh(mesh_p)
    handles = Handles.load(h_p, mesh.V, mesh.F)
    ref = tmp_path / "r.json"
    write_reference(compare(mesh, handles, methods=[nudged, "face-ik"], timing=False), ref)
    assert load_reference(ref)["methods"]["face-ik"]["status"] == "skipped"
    registry.unregister("deformer", nudged)
    with pytest.raises(Exception, match="test-nudged"):
        check_reference(mesh, handles, ref)
    registry.register(Nudged)
    _, devs = check_reference(mesh, handles, ref)
    assert not any(d.failed for d in devs)


def test_python_helper_passes_unchanged_and_fails_on_a_change(tmp_path, nudged):
    mesh_p, h_p = bar()
    mesh = load_mesh(mesh_p)
    handles = Handles.load(h_p, mesh.V, mesh.F)
    ref = tmp_path / "refs" / "bar.json"
    with pytest.raises(AssertionError, match="--igl-face-update-references"):
        assert_matches_reference(mesh, handles, ref, methods=["laplacian", nudged])
    assert_matches_reference(mesh, handles, ref, methods=["laplacian", nudged], update=True)
    report = assert_matches_reference(mesh, handles, ref)  # the reference's methods
    assert set(report.results) == {"laplacian", nudged}
    Nudged.nudge = np.array([0.0, 1e-5 * mesh.bbox_diagonal, 0.0])
    with pytest.raises(AssertionError) as exc:
        assert_matches_reference(mesh, handles, ref)
    msg = str(exc.value)
    assert f"{nudged}: moved by 1e-05 of the diagonal at vertex {mesh.n_vertices - 1}" in msg
    assert "laplacian" not in msg.split("\n", 1)[1]
    Nudged.nudge = np.array([0.0, 1e-8 * mesh.bbox_diagonal, 0.0])
    assert_matches_reference(mesh, handles, ref)  # far below the tolerance: passes


def test_shared_knight_write_then_check(tmp_path, capsys):
    from conftest import data_path

    data_path("meshes/decimated-knight.off")
    ref = tmp_path / "knight.json"
    assert main(["compare", "libigl:knight", "--methods", "arap,laplacian,biharmonic",
                 "--write-reference", str(ref)]) == 0
    assert main(["compare", "libigl:knight", "--check", str(ref)]) == 0
    doc = json.loads(ref.read_text())
    from igl_face.deform.compare import libigl_setup

    mesh, _ = libigl_setup("knight")
    W = decode_vertices(doc["methods"]["arap"]["vertices"], mesh.V)
    W[100] += np.array([0.6, 0.8, 0.0]) * 1e-5 * mesh.bbox_diagonal
    doc["methods"]["arap"]["vertices"] = encode_vertices(W, mesh.V)
    ref.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["compare", "libigl:knight", "--check", str(ref)]) == 1
    # the reference stores float32: the shift reads back as 1e-5 to within its rounding (6e-8)
    found = re.search(r"arap: moved by (\S+) of the diagonal at vertex 100", capsys.readouterr().err)
    assert found and float(found.group(1)) == pytest.approx(1e-5, rel=0.02)


def test_pytest_plugin_update_then_check(pytester):
    d = samples_dir()
    pytester.makepyfile(test_user=f'''
        import igl_face

        def test_bar(igl_face_reference):
            mesh = igl_face.load_mesh({str(d / "bar.obj")!r})
            handles = igl_face.Handles.load({str(d / "bar-handles.json")!r}, mesh.V, mesh.F)
            igl_face_reference(mesh, handles, "references/bar.json", methods=["laplacian", "biharmonic"])
    ''')
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    r.assert_outcomes(failed=1)
    r.stdout.fnmatch_lines(["*no reference*--igl-face-update-references*"])
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--igl-face-update-references")
    r.assert_outcomes(passed=1)
    ref = pytester.path / "references" / "bar.json"
    assert json.loads(ref.read_text())["format"] == REFERENCE_FORMAT
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    r.assert_outcomes(passed=1)
    doc = json.loads(ref.read_text())
    mesh = load_mesh(d / "bar.obj")
    W = decode_vertices(doc["methods"]["biharmonic"]["vertices"], mesh.V)
    W[3, 2] -= 1e-5 * mesh.bbox_diagonal
    doc["methods"]["biharmonic"]["vertices"] = encode_vertices(W, mesh.V)
    ref.write_text(json.dumps(doc))
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    r.assert_outcomes(failed=1)
    r.stdout.fnmatch_lines(["*biharmonic: moved by 1e-05 of the diagonal at vertex 3*"])


def test_a_reference_needs_a_folder(tmp_path):
    mesh_p, h_p = bar()
    mesh = load_mesh(mesh_p)
    report = compare(mesh, Handles.load(h_p, mesh.V, mesh.F), methods=["laplacian"], timing=False)
    with pytest.raises(IglFaceError, match="does not exist"):
        write_reference(report, tmp_path / "no" / "such" / "ref.json")


def test_sketched_reference_catches_one_moved_vertex_and_ignores_rounding(tmp_path):
    from igl_face.deform.compare import compare
    from igl_face.deform.reference import compare_to_reference, make_reference, sketch_vertices
    from igl_face.mesh.samples import sample

    mesh, handles = sample("plane")
    report = compare(mesh, handles, methods=["biharmonic"], timing=False)
    ref = make_reference(report, store="sketch")
    entry = ref["methods"]["biharmonic"]
    assert "vertices" not in entry and np.asarray(entry["sketch"]["data"]).shape == (64, 3)
    assert all(not d.failed for d in compare_to_reference(report, ref))
    V = report.results["biharmonic"].V
    diag = mesh.bbox_diagonal
    noisy = V * (1 + 1e-14)
    assert np.linalg.norm(sketch_vertices(noisy, mesh.V) - sketch_vertices(V, mesh.V)) < 1e-10
    moved = V.copy()
    moved[7, 2] += 1e-5 * diag
    d = np.linalg.norm(sketch_vertices(moved, mesh.V) - sketch_vertices(V, mesh.V))
    assert 0.5e-5 < d < 1.5e-5  # one vertex moved by 1e-5 of the diagonal shows as about that
