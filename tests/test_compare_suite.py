"""compare-suite (a collection of cases, one summary, the regression run) and fit-compare (stage grid)."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from conftest import data_path
from matplotlib.image import imread

from igl_face import IglFaceError
from igl_face.cli import main
from igl_face.deform.reference import decode_vertices, encode_vertices
from igl_face.deform.suite import load_suite, run_suite
from igl_face.mesh import load_mesh
from igl_face.mesh.samples import samples_dir


def write_suite(tmp_path, shared: bool) -> object:
    d = samples_dir()
    lines = ['methods = ["arap", "laplacian@rotations=blend", "biharmonic"]', 'references = "refs"', ""]
    for name in ("bar", "plane", "bumpy"):
        lines += ["[[case]]", f'name = "{name}"', f'mesh = {json.dumps(str(d / (name + ".obj")))}',
                  f'handles = {json.dumps(str(d / (name + "-handles.json")))}', ""]
    (tmp_path / "more").mkdir()
    for name in ("sphere",):
        for ext in (".obj", "-handles.json"):
            (tmp_path / "more" / (name + ext)).write_bytes((d / (name + ext)).read_bytes())
    lines += ["[[folder]]", 'path = "more"', 'methods = ["arap", "biharmonic"]', ""]
    if shared:
        lines += ["[[case]]", 'name = "knight"', 'mesh = "libigl:knight"', "",
                  "[[case]]", 'name = "sfm-smile"', 'mesh = "model:sfm"', 'methods = ["arap", "face-ik"]', ""]
    p = tmp_path / "suite.toml"
    p.write_text("\n".join(lines))
    return p


def test_load_suite_refuses_mistakes(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[[case]]\nmesh = 3\n")
    with pytest.raises(IglFaceError, match="needs mesh"):
        load_suite(p)
    p.write_text("colour = 'x'\n[[case]]\nmesh = 'a.obj'\n")
    with pytest.raises(IglFaceError, match="unknown key"):
        load_suite(p)
    p.write_text("[[case]]\nmesh = 'a.obj'\n[[case]]\nmesh = 'b/a.obj'\n")
    with pytest.raises(IglFaceError, match="used twice"):
        load_suite(p)
    p.write_text("not = [toml")
    with pytest.raises(IglFaceError, match="not TOML"):
        load_suite(p)


def test_suite_in_process_executor_and_its_summary(tmp_path):
    suite = write_suite(tmp_path, shared=False)
    s = load_suite(suite)
    assert [c.name for c in s.cases] == ["bar", "plane", "bumpy", "sphere"]
    assert s.cases[-1].methods == ("arap", "biharmonic")
    with ThreadPoolExecutor(2) as ex:  # any Executor: the batch engine's too
        doc = run_suite(s, tmp_path / "out", executor=ex, progress=False)
    assert doc["status"] == 0 and not doc["errors"]
    for c in doc["cases"]:
        assert c["verdict"]["ranking"], c["case"]
        assert (tmp_path / "out" / c["case"] / "report.md").is_file()
    md = (tmp_path / "out" / "summary.md").read_text()
    assert all(f"| {n} |" in md for n in ("bar", "plane", "bumpy", "sphere"))
    img = imread(tmp_path / "out" / "summary.png")
    assert img.shape[0] > 4 * 150 and img[..., :3].std() > 0.05


def test_compare_suite_cli_five_cases_with_check(tmp_path, capsys):
    data_path("meshes/decimated-knight.off")
    data_path("sfm/sfm_shape_3448.bin")
    suite = write_suite(tmp_path, shared=True)
    out = tmp_path / "out"
    rc = main(["compare-suite", str(suite), "--out", str(out / "w"), "--write-references", "--workers", "2"])
    assert rc == 0
    refs = sorted(p.name for p in (tmp_path / "refs").iterdir())
    assert refs == ["bar.json", "bumpy.json", "knight.json", "plane.json", "sfm-smile.json", "sphere.json"]
    capsys.readouterr()
    assert main(["compare-suite", str(suite), "--out", str(out / "c"), "--check", "--workers", "2"]) == 0
    cap = capsys.readouterr()
    assert "check: 6 cases, 0 methods moved or changed" in cap.out
    doc = json.loads((out / "c" / "summary.json").read_text())
    assert doc["mode"] == "check" and len(doc["cases"]) == 6 and doc["status"] == 0
    assert "compare-suite: 6/6" in cap.err or "6/6" in cap.err  # the progress bar
    # a deliberate change of 1e-5 of the diagonal in one method's result of one case
    ref = tmp_path / "refs" / "plane.json"
    r = json.loads(ref.read_text())
    mesh = load_mesh(samples_dir() / "plane.obj")
    W = decode_vertices(r["methods"]["biharmonic"]["vertices"], mesh.V)
    W[5] += np.array([0.0, 0.0, 1e-5]) * mesh.bbox_diagonal
    r["methods"]["biharmonic"]["vertices"] = encode_vertices(W, mesh.V)
    ref.write_text(json.dumps(r))
    assert main(["compare-suite", str(suite), "--out", str(out / "c2"), "--check", "--workers", "2"]) == 1
    cap = capsys.readouterr()
    assert "MOVED plane: biharmonic: moved by 1e-05 of the diagonal at vertex 5" in cap.err
    assert "1 methods moved or changed" in cap.out
    assert "biharmonic: moved by 1e-05" in (out / "c2" / "summary.md").read_text()


def test_compare_suite_check_needs_references(tmp_path, capsys):
    suite = write_suite(tmp_path, shared=False)
    assert main(["compare-suite", str(suite), "--out", str(tmp_path / "o"), "--check"]) == 2
    assert "no reference" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_fit_compare_on_the_shared_photos(tmp_path, capsys):
    faces = data_path("faces/takeo.pts").parent
    data_path("sfm/sfm_shape_3448.bin")
    out = tmp_path / "fc"
    rc = main(["fit-compare", "--folder", str(faces), "--vary", "contour=model-contour,convex-hull",
               "--vary", "refine=gauss-newton,none", "--repeats", "1", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "fit-compare.json").read_text())
    assert doc["combinations"] == [
        "contour=model-contour refine=gauss-newton", "contour=model-contour refine=none",
        "contour=convex-hull refine=gauss-newton", "contour=convex-hull refine=none"]
    for c in doc["combinations"]:
        rows = doc["fits"][c]
        assert sorted(r["photo"] for r in rows) == ["einstein", "image_0010", "takeo"]
        for r in rows:
            assert 0 < r["landmark_error_px"] < 15 and 0 < r["outline_distance_px"] < 15
            assert r["iterations"] >= 1
        s = doc["summary"][c]["landmark_error_px"]
        assert s["mean"] == pytest.approx(np.mean([r["landmark_error_px"] for r in rows]))
        assert s["median"] == pytest.approx(np.median([r["landmark_error_px"] for r in rows]))
    refine_off = doc["fits"]["contour=model-contour refine=none"][0]["stages"]["refine"]
    assert refine_off is None
    img = imread(out / "overlays.png")
    assert img.shape[0] > img.shape[1] * 0.5
    md = (out / "fit-compare.md").read_text()
    assert "mean" in md and "median" in md and "## Per photo" in md
    assert main(["fit-compare", "--folder", str(faces), "--vary", "contour=no-such",
                 "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
