"""``igl-face info/clean/simplify/demo``: outputs, reports, refusals, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from igl_face import load_mesh
from igl_face.cli import main
from igl_face.deform import handles_io
from igl_face.demo import damaged_bumpy
from igl_face.mesh import io as meshio
from igl_face.mesh.samples import sample_path


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_info_json(capsys):
    code, out, _ = run(capsys, "info", str(sample_path("bar")), "--json")
    info = json.loads(out)
    assert code == 0 and info["closed"] and info["manifold"] and info["genus"] == 0
    code, out, _ = run(capsys, "info", str(sample_path("plane")))
    assert code == 0 and "boundary_loops" in out


def test_clean_writes_output_and_report(capsys, tmp_path):
    V, F = damaged_bumpy()
    src = tmp_path / "damaged.obj"
    meshio.write(src, V, F)
    hsrc = tmp_path / "h.json"
    (tmp_path / "h.json").write_text(json.dumps({"vertices": [0, 40, 800]}))
    out = tmp_path / "clean.ply"
    code, text, err = run(capsys, "clean", str(src), str(out), "--close-holes", "20", "--min-component", "10",
                          "--handles", str(hsrc), "--handles-out", str(tmp_path / "h2.json"), "--json")
    assert code == 0, err
    rep = json.loads(text)
    m = load_mesh(out)
    assert rep["after"]["n_faces"] == m.n_faces and rep["after"]["components"] == 1
    assert rep["before"]["components"] == 2
    h = handles_io.read(tmp_path / "h2.json", m.V, m.F)
    assert np.array_equal(h.targets, V[[0, 40, 800]]) and np.array_equal(h.points(m.V), V[[0, 40, 800]])
    code, text, _ = run(capsys, "clean", str(src), str(tmp_path / "c2.obj"))
    assert code == 0 and "remove_duplicate_faces" in text and "wrote" in text


def test_simplify(capsys, tmp_path):
    out = tmp_path / "coarse.stl"
    code, text, _ = run(capsys, "simplify", str(sample_path("bar")), str(out), "--faces", "800", "--json")
    assert code == 0
    rep = json.loads(text)
    assert rep["faces"] == load_mesh(out).n_faces and abs(rep["faces"] - 800) < 40
    code, _, _ = run(capsys, "simplify", str(sample_path("bar")), str(tmp_path / "r.obj"), "--ratio", "0.5")
    assert code == 0 and (tmp_path / "r.obj").exists()


def test_refuses_to_overwrite_an_input(capsys, tmp_path):
    src = tmp_path / "m.obj"
    plane = load_mesh(sample_path("plane"))
    meshio.write(src, plane.V, plane.F)
    before = src.read_bytes()
    same = str(tmp_path / "." / "m.obj")
    for cmd in (["clean", str(src), str(src)], ["simplify", str(src), same, "--ratio", "0.5"]):
        code, _, err = run(capsys, *cmd)
        assert code == 2 and "refusing to overwrite" in err
    assert src.read_bytes() == before


def test_bad_input_is_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    for cmd in (["info", str(bad)], ["clean", str(bad), str(tmp_path / "o.obj")],
                ["simplify", str(bad), str(tmp_path / "o.obj"), "--faces", "1"]):
        code, _, err = run(capsys, *cmd)
        assert code == 2 and err.startswith("igl-face: error: ") and "bad.off" in err
        assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "o.obj").exists()
    with pytest.raises(SystemExit):
        main(["simplify", str(bad), "x.obj"])  # --faces or --ratio is required


def test_demo(capsys, tmp_path):
    code, out, _ = run(capsys, "demo", "--out", str(tmp_path / "d"), "--steps", "samples,clean,simplify")
    assert code == 0
    for name in ("samples/bar.obj", "samples/bar-handles.json", "bumpy-cleaned.obj", "bar-coarse.obj"):
        assert (tmp_path / "d" / name).is_file() and str(tmp_path / "d" / name) in out
    cleaned = load_mesh(tmp_path / "d" / "bumpy-cleaned.obj")
    from igl_face.mesh.topology import mesh_info

    assert mesh_info(cleaned)["components"] == 1
    code, _, err = run(capsys, "demo", "--out", str(tmp_path / "d"), "--steps", "nope")
    assert code == 2 and "unknown demo step" in err
    code, out, _ = run(capsys, "demo", "--list")
    assert code == 0 and "clean" in out.split()
