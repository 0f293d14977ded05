"""The igl-face .npz model format: round trips, any model converts, bad files are named."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path
from igl_face_plugins.model_npz import model_arrays, read_model_npz

from igl_face.cli import main
from igl_face.errors import ModelError
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.model_io import clear_model_cache, load_model, save_model_npz

FIELDS = ("mean", "identity_basis", "identity_std", "expression_basis", "expression_bounds", "faces",
          "landmark_vertices", "contour_right", "contour_left")


def toy_model(**kw) -> MorphableModel:
    rng = np.random.default_rng(0)
    n = 6
    lm = np.full(68, -1)
    lm[30] = 2
    args = {
        "mean": rng.standard_normal((n, 3)), "identity_basis": rng.standard_normal((3 * n, 2)),
        "identity_std": np.array([2.0, 1.0]), "expression_basis": rng.standard_normal((3 * n, 3)),
        "expression_kind": "pca", "faces": np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]]),
        "landmark_vertices": lm, "contour_right": np.array([0, 1]), "contour_left": np.array([4, 5]),
        "expression_names": ("a", "b", "c"), "name": "toy", "units": "m",
        "symmetry": np.array([5, 4, 3, 2, 1, 0]),
    }
    args.update(kw)
    return MorphableModel(**args)


def assert_same(a: MorphableModel, b: MorphableModel) -> None:
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert (a.expression_kind, a.expression_names, a.name, a.units) == (
        b.expression_kind, b.expression_names, b.name, b.units)
    if a.symmetry is None:
        assert b.symmetry is None
    else:
        np.testing.assert_array_equal(a.symmetry, b.symmetry)


def test_round_trip_toy(tmp_path):
    m = toy_model()
    p = save_model_npz(m, tmp_path / "toy.npz")
    back = load_model(p)
    assert_same(m, back)
    rng = np.random.default_rng(1)
    a, e = rng.standard_normal(2), rng.standard_normal(3)
    np.testing.assert_array_equal(m.shape(a, e), back.shape(a, e))


def test_round_trip_sfm(tmp_path):
    data_path("sfm")
    sfm = load_model("sfm")
    p = tmp_path / "sfm.npz"
    assert main(["convert-model", "sfm", str(p)]) == 0
    back = load_model(str(p))
    assert_same(sfm, back)
    assert back.symmetry is None and np.all(np.isinf(back.expression_bounds[:, 1]))
    with np.load(p) as z:
        assert z["identity_basis"].dtype == np.float64 and str(z["format"]) == "igl-face-model"
        assert int(z["format_version"]) == 1


def test_blendshapes_no_expressions_and_bounds(tmp_path):
    m = toy_model(expression_kind="blendshapes", expression_bounds=np.array([[0, 1], [0, 2], [0, np.inf]]))
    back = load_model(save_model_npz(m, tmp_path / "b.npz"))
    assert_same(m, back)
    m0 = toy_model(expression_basis=np.zeros((18, 0)), expression_names=())
    back0 = load_model(save_model_npz(m0, tmp_path / "z.npz"))
    assert back0.n_expression == 0 and back0.expression_names == ()


def test_float32_and_int32_accepted(tmp_path):
    arrays = model_arrays(toy_model())
    for k in ("mean", "identity_basis", "expression_basis"):
        arrays[k] = arrays[k].astype(np.float32)
    arrays["faces"] = arrays["faces"].astype(np.int32)
    np.savez(tmp_path / "f32.npz", **arrays)
    m = read_model_npz(tmp_path / "f32.npz")
    assert m.mean.dtype == np.float64 and m.faces.dtype == np.int64


def test_npz_loader_plugin_and_cache(tmp_path):
    p = save_model_npz(toy_model(), tmp_path / "c.npz")
    clear_model_cache()
    a = load_model("npz", path=str(p))
    assert load_model(str(p)) is a
    save_model_npz(toy_model(name="other"), p)
    assert load_model(str(p)).name == "other"


def test_save_is_atomic_and_checks_suffix(tmp_path):
    with pytest.raises(ModelError, match=r"must end in \.npz"):
        save_model_npz(toy_model(), tmp_path / "m.bin")
    with pytest.raises(ModelError, match="expected a MorphableModel"):
        save_model_npz({"mean": 1}, tmp_path / "m.npz")
    assert list(tmp_path.iterdir()) == []


def _write(tmp_path, **changes):
    arrays = model_arrays(toy_model())
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    return p


@pytest.mark.parametrize(
    "changes,match",
    [
        ({"mean": None}, "missing mean"),
        ({"format": np.array("something")}, "format is"),
        ({"format_version": np.array(7)}, "format_version 7 is not supported"),
        ({"mean": np.zeros((6, 2))}, r"mean must be \(N,3\)"),
        ({"identity_basis": np.zeros((17, 2))}, "identity basis must be"),
        ({"identity_std": np.array([1.0, -1.0])}, "identity_std must be positive"),
        ({"expression_basis": np.zeros((18, 2))}, "2 expression names for 3 components|expression_bounds"),
        ({"faces": np.array([[0, 1, 9]])}, "faces must be"),
        ({"faces": np.array([[0.0, 1.0, 2.0]])}, "faces must hold integers"),
        ({"landmark_vertices": np.zeros(60, np.int64)}, r"landmark_vertices must be \(68,\)"),
        ({"contour_left": np.array([99])}, "contour_left must be"),
        ({"mean": np.full((6, 3), np.nan)}, "mean contains NaN"),
        ({"expression_kind": np.array("linear")}, "unknown expression kind"),
        ({"symmetry": np.arange(5)}, r"symmetry must be \(6,\)"),
        ({"name": np.array(3)}, "name must be a text scalar"),
    ],
)
def test_bad_npz_named(tmp_path, changes, match):
    p = _write(tmp_path, **changes)
    with pytest.raises(ModelError, match=match) as exc:
        load_model(str(p))
    assert "bad.npz" in str(exc.value)


def test_not_an_npz(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"PK\x03\x04 this is not a zip")
    with pytest.raises(ModelError, match=r"junk\.npz: not a readable \.npz"):
        load_model(str(p))
    with pytest.raises(ModelError, match="model file not found"):
        load_model(str(tmp_path / "none.npz"))
    obj = tmp_path / "obj.npz"
    np.savez(obj, mean=np.array([object()], dtype=object))
    with pytest.raises(ModelError, match=r"obj\.npz"):
        load_model(str(obj))


def test_load_model_names(tmp_path):
    from igl_face.errors import PluginError

    with pytest.raises(PluginError, match="no model plugin named 'sfn'; did you mean 'sfm'"):
        load_model("sfn")
    with pytest.raises(ModelError, match="not a model file igl-face can read"):
        load_model(str(tmp_path / "model.obj"))


def test_model_info_cli(tmp_path, capsys):
    import json

    p = save_model_npz(toy_model(), tmp_path / "i.npz")
    assert main(["model-info", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["vertices"] == 6 and info["identity_components"] == 2
    assert info["expression_components"] == 3 and info["landmarks_with_vertex"] == 1
    assert main(["model-info", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err


def test_plugin_conformance():
    from igl_face.testing import check_plugin

    check_plugin("model", "npz")


@pytest.mark.parametrize("saver", [np.savez, np.savez_compressed])
def test_damaged_npz_never_crashes(tmp_path, saver):
    """Random byte changes and truncations give a ModelError (or a valid model), never another error."""
    import random

    src = tmp_path / "ok.npz"
    saver(src, **model_arrays(toy_model()))
    data = src.read_bytes()
    rng = random.Random(0)
    p = tmp_path / "damaged.npz"
    errors = 0
    for _ in range(150):
        b = bytearray(data)
        for _ in range(rng.randint(1, 3)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        if rng.random() < 0.2:
            b = b[:rng.randrange(len(b))]
        p.write_bytes(bytes(b))
        try:
            read_model_npz(p)
        except ModelError as exc:
            assert "damaged.npz" in str(exc)
            errors += 1
    assert errors > 0
