"""``igl-face swap-mouth`` and ``igl-face edit``: outputs written atomically, inputs kept, clear errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import data_path

from igl_face.cli import main
from igl_face.cli.apps import method_outputs, parse_drag
from igl_face.cli.params import plugin_params
from igl_face.errors import HandleError
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import read_image
from igl_face.registry import registry


@pytest.fixture
def faces(tmp_path):
    """Copies of the shared photos in a private folder (so the test can see every file written)."""
    src = data_path("faces")
    d = tmp_path / "in"
    d.mkdir()
    for f in ("einstein.jpg", "einstein.pts", "takeo.ppm", "takeo.pts", "image_0010.png", "image_0010.pts"):
        shutil.copy(src / f, d / f)
    return d


def _files(d):
    return sorted(p.name for p in d.iterdir())


def _swap_args(faces, out, *extra, source="einstein", target="takeo"):
    ext = {"einstein": "jpg", "takeo": "ppm", "image_0010": "png"}
    return ["swap-mouth", "--source", str(faces / f"{source}.{ext[source]}"),
            "--source-landmarks", str(faces / f"{source}.pts"),
            "--target", str(faces / f"{target}.{ext[target]}"),
            "--target-landmarks", str(faces / f"{target}.pts"), "--out", str(out), *extra]


def test_swap_mouth_writes_result_side_file_and_preview(faces, tmp_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    before = {p.name: p.read_bytes() for p in faces.iterdir()}
    out = out_dir / "swapped.png"
    assert main(_swap_args(faces, out, "--preview", str(out_dir / "preview.png"))) == 0
    assert _files(out_dir) == ["preview.png", "swapped.json", "swapped.png"]  # no temporary files left
    assert {p.name: p.read_bytes() for p in faces.iterdir()} == before
    res, tgt = read_image(out), read_image(faces / "takeo.ppm")
    assert res.shape == tgt.shape and res.dtype == tgt.dtype
    info = json.loads((out_dir / "swapped.json").read_text())
    changed = (res != tgt).any(axis=2)
    assert info["region"]["name"] == "mouth" and info["pixels"] >= changed.sum() > 50
    x0, y0, x1, y1 = info["bbox"]
    outside = np.ones_like(changed)
    outside[y0:y1, x0:x1] = False
    assert not changed[outside].any()
    assert "swapped.json" in capsys.readouterr().out


def test_swap_mouth_says_when_it_upsamples(faces, tmp_path, capsys):
    out = tmp_path / "up.png"
    prev = tmp_path / "prev.png"
    assert main(_swap_args(faces, out, "--preview", str(prev), source="einstein", target="image_0010")) == 0
    err = capsys.readouterr().err
    notes = [ln for ln in err.splitlines() if "upsampled" in ln]
    assert len(notes) == 1 and notes[0].startswith("igl-face: note:")
    factor = json.loads(out.with_suffix(".json").read_text())["resampling"]["factor"]
    assert f"{factor:.1f}x" in notes[0] and factor > 2.5
    # the preview: three tiles of one height side by side (before, after, region), labels above
    pv = read_image(prev)
    assert pv.ndim == 3 and pv.shape[1] > 2.5 * pv.shape[0]
    # the other way round the source is larger: no note
    assert main(_swap_args(faces, tmp_path / "down.png", source="image_0010", target="einstein")) == 0
    assert "upsampled" not in capsys.readouterr().err


def test_swap_mouth_grey_target_stays_grey(faces, tmp_path):
    out = tmp_path / "grey.png"
    assert main(_swap_args(faces, out, "--no-expression", source="takeo", target="einstein")) == 0
    img = read_image(out)
    assert img.ndim == 2 and img.shape == read_image(faces / "einstein.jpg").shape
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["carry_expression"] is False


def test_swap_mouth_refuses_to_overwrite_an_input(faces, capsys):
    target = faces / "takeo.ppm"
    before = target.read_bytes()
    assert main(_swap_args(faces, target)) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert target.read_bytes() == before


def test_swap_mouth_clear_errors(faces, tmp_path, capsys, monkeypatch):
    out = tmp_path / "x.png"
    bad = faces / "broken.png"
    bad.write_text("not an image")
    args = _swap_args(faces, out)
    args[args.index("--target") + 1] = str(bad)
    assert main(args) == 2
    assert "not a readable image" in capsys.readouterr().err
    # landmarks of another photo
    args = _swap_args(faces, out)
    args[args.index("--target-landmarks") + 1] = str(faces / "image_0010.pts")
    assert main(args) == 2
    assert "outside the 150x225 image" in capsys.readouterr().err
    # no model
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("IGL_FACE_DATA", str(empty))
    monkeypatch.setenv("IGL_FACE_CACHE", str(empty))
    assert main(_swap_args(faces, out)) == 2
    err = capsys.readouterr().err
    assert "not installed" in err and "IGL_FACE_DATA" in err
    assert main([*_swap_args(faces, out), "--model", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err
    assert not out.exists()


def _edit_args(faces, out, *extra, drags=None):
    lm = load_landmarks(faces / "takeo.pts")
    x0, y0 = lm[48]
    drags = drags or [f"{x0},{y0}:{x0 - 5},{y0}"]
    args = ["edit", "--image", str(faces / "takeo.ppm"), "--landmarks", str(faces / "takeo.pts"),
            "--out", str(out), *extra]
    for d in drags:
        args += ["--drag", d]
    return args


def test_edit_all_methods_writes_one_photo_each(faces, tmp_path, capsys):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "edited.png"
    assert main(_edit_args(faces, out, "--method", "all", "--preview", str(out_dir / "cmp.png"))) == 0
    names = registry.names("deformer")
    expected = sorted([f"edited-{m}.png" for m in names] + ["cmp.png"])
    assert _files(out_dir) == expected
    src = read_image(faces / "takeo.ppm")
    for m in names:
        img = read_image(out_dir / f"edited-{m}.png")
        assert img.shape == src.shape and np.any(img != src)
    text = capsys.readouterr().out
    for m in names:
        assert f": {m} (" in text and "drag end reached to" in text


def test_edit_one_method_with_params_and_anchor(faces, tmp_path, capsys):
    lm = load_landmarks(faces / "takeo.pts")
    out = tmp_path / "e.png"
    ax, ay = lm[57]
    assert main(_edit_args(faces, out, "--method", "face-ik", "--param", "sigma=0.02",
                           "--anchor", f"{ax},{ay}")) == 0
    assert out.exists()
    err_px = float(capsys.readouterr().out.split("reached to ")[1].split(" px")[0])
    assert err_px < 1.0


def test_edit_clear_errors(faces, tmp_path, capsys):
    out = tmp_path / "e.png"
    assert main(_edit_args(faces, out, drags=["1,1:5,5"])) == 2
    assert "drag 1 starts off the face at (1, 1)" in capsys.readouterr().err
    assert main(_edit_args(faces, out, drags=["1,1"])) == 2
    assert "expected X0,Y0:X1,Y1" in capsys.readouterr().err
    assert main(_edit_args(faces, out, "--method", "no-such")) == 2
    assert "no deformer plugin named 'no-such'" in capsys.readouterr().err
    assert main(_edit_args(faces, faces / "takeo.ppm")) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert not out.exists()


def test_argument_parsers():
    assert parse_drag("1,2:3.5,4") == (1.0, 2.0, 3.5, 4.0)
    with pytest.raises(HandleError):
        parse_drag("1,2,3,4")
    assert plugin_params("deformer", "face-ik", ["sigma=0.5", "relative=true"]) == {
        "sigma": 0.5, "relative": True}
    assert method_outputs("a/b.png", ["x"]) == {"x": __import__("pathlib").Path("a/b.png")}
    assert method_outputs("a/b.png", ["x", "y"])["y"].name == "b-y.png"
