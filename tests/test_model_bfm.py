"""The Basel Face Model loaders on small synthetic files in the 2017 (HDF5) and 2009 (MATLAB) layouts:
loading, conventions (variances vs deviations, micrometres, 1-based and inward triangles, colour),
the landmark mapping, fitting, conversion to .npz, and bad files. Nothing of the real BFM is used."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import scipy.io

import igl_face
from igl_face.errors import ModelError
from igl_face.fitting.camera import Camera, rotation_from_euler
from igl_face.fitting.model_io import clear_model_cache, load_model, save_model_npz
from igl_face.fitting.state import fit_cache

N_SIDE = 18
P, Q = 12, 4
MAPPED = {9: 0, 31: 0, 37: 0, 40: 0, 43: 0, 46: 0, 49: 0, 52: 0, 55: 0, 58: 0, 34: 0, 28: 0, 22: 0, 23: 0,
          18: 0, 27: 0, 20: 0, 25: 0, 63: 0, 67: 0}


def grid():
    """A dome 'face' (y up, looking down +z), its triangles wound inwards (as BFM 2009's are)."""
    c = np.linspace(-1.0, 1.0, N_SIDE)
    X, Y = np.meshgrid(c * 70, -c * 90)
    Z = 60 * np.sqrt(np.maximum(1 - (X / 80) ** 2 - (Y / 100) ** 2, 0.05))
    Z += 25 * np.exp(-(X**2 + (Y + 10) ** 2) / 200)
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    F = []
    for i in range(N_SIDE - 1):
        for j in range(N_SIDE - 1):
            a, b, d, e = i * N_SIDE + j, i * N_SIDE + j + 1, (i + 1) * N_SIDE + j, (i + 1) * N_SIDE + j + 1
            F += [[a, b, d], [b, e, d]]  # clockwise from +z: inward
    return V, np.array(F)


def vertex_at(V, x, y):
    return int(np.argmin((V[:, 0] - x) ** 2 + (V[:, 1] - y) ** 2))


def spots(V):
    """Landmark positions (mm) of the mapped ibug points, and contour candidates per side."""
    pos = {9: (0, -85), 31: (0, -10), 37: (-40, 25), 40: (-12, 25), 43: (12, 25), 46: (40, 25),
           49: (-25, -45), 52: (0, -38), 55: (25, -45), 58: (0, -55), 34: (0, -25), 28: (0, 20),
           22: (-10, 40), 23: (10, 40),
           18: (-50, 42), 27: (50, 42), 20: (-30, 48), 25: (30, 48), 63: (0, -42), 67: (0, -50)}
    lm = {k: vertex_at(V, *xy) for k, xy in pos.items()}
    right = sorted({vertex_at(V, -68, y) for y in np.linspace(30, -80, 10)})
    left = sorted({vertex_at(V, 68, y) for y in np.linspace(30, -80, 10)})
    return lm, right, left


def write_mapping(tmp_path, V, name="map"):
    lm, right, left = spots(V)
    toml = "[landmark_mappings]\n" + "".join(f"{k} = {v}\n" for k, v in sorted(lm.items()))
    m = tmp_path / f"{name}.txt"
    m.write_text(toml)
    c = tmp_path / f"{name}_contours.json"
    c.write_text(json.dumps({"model_contour": {"right_contour": right, "left_contour": left}}))
    return m, c, lm


def smooth_basis(V, k, seed):
    rng = np.random.default_rng(seed)
    X = V / [70.0, 90.0, 60.0]
    feats = np.column_stack([np.ones(len(V)), X, X**2, X[:, [0]] * X[:, [1]], X[:, [1]] * X[:, [2]]])
    B = np.column_stack([(feats @ rng.normal(0, 1, (feats.shape[1], 3))).ravel() for _ in range(k)])
    Qm, _ = np.linalg.qr(B)
    return Qm


@pytest.fixture
def bfm2017(tmp_path):
    V, F = grid()
    n = len(V)
    B = smooth_basis(V, P, 1)
    E = smooth_basis(V, Q, 2)
    var = np.linspace(400.0, 20.0, P)
    evar = np.linspace(30.0, 5.0, Q)
    emean = np.tile([0.0, 0.0, 0.5], n)
    colour = np.clip(0.5 + 0.3 * np.sin(V.ravel() / 20), 0, 1)
    path = tmp_path / "model2017-1_bfm_nomouth.h5"
    with h5py.File(path, "w") as f:
        f["shape/model/mean"] = V.ravel().astype(np.float32)
        f["shape/model/pcaBasis"] = B.astype(np.float32)
        f["shape/model/pcaVariance"] = var.astype(np.float32)
        f["shape/representer/cells"] = F.T.astype(np.int32)
        f["shape/representer/points"] = V.T.astype(np.float32)
        f["expression/model/mean"] = emean.astype(np.float32)
        f["expression/model/pcaBasis"] = E.astype(np.float32)
        f["expression/model/pcaVariance"] = evar.astype(np.float32)
        f["color/model/mean"] = colour.astype(np.float32)
    m, c, lm = write_mapping(tmp_path, V)
    return {"path": path, "V": V, "F": F, "B": B, "E": E, "var": var, "evar": evar, "emean": emean,
            "colour": colour, "mapping": m, "contours": c, "lm": lm}


@pytest.fixture
def bfm2009(tmp_path):
    V, F = grid()
    B = smooth_basis(V, P, 3)
    std = np.linspace(20.0, 4.0, P)
    colour = np.clip(128 + 60 * np.sin(V.ravel() / 20), 0, 255)
    path = tmp_path / "01_MorphableModel.mat"
    scipy.io.savemat(path, {"shapeMU": (V.ravel() * 1000.0)[:, None].astype(np.float32),
                            "shapePC": B.astype(np.float32),
                            "shapeEV": (std * 1000.0)[:, None].astype(np.float32),
                            "tl": (F + 1).astype(np.float64), "texMU": colour[:, None].astype(np.float32)})
    m, c, lm = write_mapping(tmp_path, V)
    return {"path": path, "V": V, "F": F, "B": B, "std": std, "colour": colour, "mapping": m, "contours": c,
            "lm": lm}


def mean_normal_z(V, F):
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    return float(np.cross(e1, e2)[:, 2].sum())


def test_bfm2017_loads_with_its_conventions(bfm2017):
    d = bfm2017
    m = load_model(str(d["path"]), mapping=str(d["mapping"]), contours=str(d["contours"]))
    assert m.name == "bfm2017" and m.n_vertices == len(d["V"]) and m.n_identity == P and m.n_expression == Q
    assert m.expression_kind == "pca" and np.isinf(m.expression_bounds).all()
    np.testing.assert_allclose(m.mean, (d["V"].ravel() + d["emean"]).reshape(-1, 3), atol=1e-4)
    np.testing.assert_allclose(m.identity_basis, d["B"] * np.sqrt(d["var"]), atol=1e-4)
    np.testing.assert_allclose(m.identity_std, np.sqrt(d["var"]), rtol=1e-6)
    np.testing.assert_allclose(m.expression_basis, d["E"] * np.sqrt(d["evar"]), atol=1e-4)
    np.testing.assert_allclose(m.albedo, d["colour"].reshape(-1, 3), atol=1e-6)
    assert mean_normal_z(d["V"], d["F"]) < 0 < mean_normal_z(m.mean, m.faces), "triangles turned outwards"
    assert sorted(map(tuple, np.sort(m.faces, 1))) == sorted(map(tuple, np.sort(d["F"], 1)))
    for k, v in d["lm"].items():
        assert m.landmark_vertices[k - 1] == v
    assert (m.landmark_vertices[np.r_[0:8, 9:17]] == -1).all()
    assert m.contour_right.size and m.contour_left.size
    # a sample equals the PCA model's: mean + basis @ (sqrt(var) * a)
    a = np.linspace(-1, 1, P)
    expect = d["V"].ravel() + d["emean"] + d["B"] @ (np.sqrt(d["var"]) * a)
    np.testing.assert_allclose(m.shape(a).ravel(), expect, atol=1e-3)
    no_expr = load_model("bfm2017", path=str(d["path"]), mapping=str(d["mapping"]),
                         contours=str(d["contours"]), expressions=False, colour=False, max_components=5)
    assert no_expr.n_expression == 0 and no_expr.albedo is None and no_expr.n_identity == 5
    np.testing.assert_allclose(no_expr.mean, d["V"], atol=1e-4)


def test_bfm2009_loads_with_its_conventions(bfm2009):
    d = bfm2009
    m = load_model(str(d["path"]), mapping=str(d["mapping"]), contours=str(d["contours"]))
    assert m.name == "bfm2009" and m.n_identity == P and m.n_expression == 0 and m.units == "mm"
    np.testing.assert_allclose(m.mean, d["V"], atol=1e-2)  # micrometres -> millimetres
    np.testing.assert_allclose(m.identity_basis, d["B"] * d["std"], atol=1e-4)  # shapeEV: deviations
    np.testing.assert_allclose(m.albedo, d["colour"].reshape(-1, 3) / 255.0, atol=1e-6)
    assert mean_normal_z(m.mean, m.faces) > 0
    assert m.faces.min() == 0 and m.faces.max() == len(d["V"]) - 1  # 1-based tl -> 0-based


@pytest.mark.parametrize("which", ["bfm2017", "bfm2009"])
def test_fit_recovers_synthetic_face_touching_landmark_rows_only(which, request):
    d = request.getfixturevalue(which)
    m = load_model(str(d["path"]), mapping=str(d["mapping"]), contours=str(d["contours"]))
    rng = np.random.default_rng(5)
    a = rng.normal(0, 0.8, m.n_identity)
    e = rng.normal(0, 0.5, m.n_expression)
    V = m.shape(a, e)
    ok = m.landmark_vertices >= 0
    Ls = []
    for yaw in (-30.0, 0.0, 30.0):  # three views make the depth observable
        cam = Camera(3.0, rotation_from_euler(yaw, -5.0, 2.0), [320.0, 260.0])
        L = np.full((68, 2), np.nan)
        L[ok] = cam.project(V[m.landmark_vertices[ok]])
        Ls.append(L)
    r = igl_face.fit(Ls[0], (640, 520), model=m, contour="none", noise_px=0.5)
    assert r.rms_residual_px < 1.0
    if m.n_expression:
        assert r.stages["expression"].name == "pca"
    mr = igl_face.fit_multi(Ls, [(640, 520)] * 3, model=m, contour="none", noise_px=0.5)
    assert max(v.rms_residual_px for v in mr.views) < 1.0
    err = np.linalg.norm(mr.views[1].vertices - V, axis=1).mean()
    err0 = np.linalg.norm(m.mean - V, axis=1).mean()
    assert err < 0.5 * err0, f"3D error {err:.2f} mm vs {err0:.2f} mm for the mean"
    cache = fit_cache(m)
    assert cache.vertices.size <= int(ok.sum()) + m.contour_right.size + m.contour_left.size < m.n_vertices


def test_convert_to_npz_round_trip(bfm2017, tmp_path):
    d = bfm2017
    m = load_model(str(d["path"]), mapping=str(d["mapping"]), contours=str(d["contours"]))
    out = save_model_npz(m, tmp_path / "bfm.npz")
    back = load_model(str(out))
    for k in ("mean", "identity_basis", "expression_basis", "faces", "landmark_vertices", "albedo"):
        np.testing.assert_array_equal(getattr(back, k), getattr(m, k))
    assert back.expression_kind == "pca"


def test_cli_convert_and_info_with_installed_mappings(bfm2017, tmp_path, monkeypatch, capsys):
    """With the mapping files under IGL_FACE_DATA/bfm (their eos names), the CLI takes the .h5 alone."""
    from igl_face.cli import main

    d = bfm2017
    data = tmp_path / "data" / "bfm"
    data.mkdir(parents=True)
    (data / "ibug_to_bfm2017-1_bfm_nomouth.txt").write_text(d["mapping"].read_text())
    (data / "bfm2017-1_bfm_nomouth_model_contours.json").write_text(d["contours"].read_text())
    monkeypatch.setenv("IGL_FACE_DATA", str(tmp_path / "data"))
    clear_model_cache()
    assert main(["model-info", str(d["path"]), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["vertices"] == N_SIDE**2 and info["expression_kind"] == "pca"
    out = tmp_path / "conv.npz"
    assert main(["convert-model", str(d["path"]), str(out)]) == 0
    assert load_model(str(out)).n_identity == P


def test_bad_files(bfm2017, bfm2009, tmp_path, capsys):
    d = bfm2017
    kw = {"mapping": str(d["mapping"]), "contours": str(d["contours"])}
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    with pytest.raises(ModelError, match="not a readable HDF5"):
        load_model(str(bad), **kw)

    def variant(name, edit):
        p = tmp_path / name
        with h5py.File(d["path"], "r") as src, h5py.File(p, "w") as f:
            for k in ("shape/model/mean", "shape/model/pcaBasis", "shape/model/pcaVariance",
                      "shape/representer/cells"):
                f[k] = src[k][()]
            edit(f)
        return str(p)

    def drop(f):
        del f["shape/model/pcaVariance"]

    def negative(f):
        v = f["shape/model/pcaVariance"][()]
        del f["shape/model/pcaVariance"]
        f["shape/model/pcaVariance"] = -v

    def nan(f):
        v = f["shape/model/mean"][()]
        v[4] = np.nan
        del f["shape/model/mean"]
        f["shape/model/mean"] = v

    def cells(f):
        c = f["shape/representer/cells"][()]
        c[0, 0] = 10**6
        del f["shape/representer/cells"]
        f["shape/representer/cells"] = c

    def rows(f):
        b = f["shape/model/pcaBasis"][()]
        del f["shape/model/pcaBasis"]
        f["shape/model/pcaBasis"] = b[:-3]

    for name, edit, msg in (("drop.h5", drop, "no dataset 'shape/model/pcaVariance'"),
                            ("neg.h5", negative, "must be positive"), ("nan.h5", nan, "NaN"),
                            ("cells.h5", cells, "triangle indices"), ("rows.h5", rows, "shape basis")):
        with pytest.raises(ModelError, match=msg) as exc:
            load_model(variant(name, edit), **kw)
        assert name in str(exc.value)
    # the shared mapping of the real BFM 2017 names vertices this small model does not have
    big = tmp_path / "big.txt"
    big.write_text("[landmark_mappings]\n9 = 47846\n31 = 8156\n")
    with pytest.raises(ModelError, match="outside the model's"):
        load_model(str(d["path"]), mapping=str(big), contours=str(d["contours"]))
    with pytest.raises(ModelError, match="no model file given"):
        load_model("bfm2017", **kw)
    with pytest.raises(ModelError, match="file not found"):
        load_model(str(tmp_path / "missing.h5"), **kw)

    d9 = bfm2009
    kw9 = {"mapping": str(d9["mapping"]), "contours": str(d9["contours"])}
    garbage = tmp_path / "garbage.mat"
    garbage.write_bytes(b"\x00" * 300)
    with pytest.raises(ModelError, match=r"garbage\.mat"):
        load_model(str(garbage), **kw9)
    partial = tmp_path / "partial.mat"
    scipy.io.savemat(partial, {"shapeMU": np.zeros((12, 1)), "tl": np.ones((1, 3))})
    with pytest.raises(ModelError, match="has no shapePC, shapeEV"):
        load_model(str(partial), **kw9)
    zero = tmp_path / "zero.mat"
    m9 = scipy.io.loadmat(d9["path"])
    scipy.io.savemat(zero, {**{k: m9[k] for k in ("shapeMU", "shapePC", "shapeEV")}, "tl": m9["tl"] - 1})
    with pytest.raises(ModelError, match="1-based"):
        load_model(str(zero), **kw9)

    from igl_face.cli import main

    assert main(["model-info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("igl-face: error:") and "bad.h5" in err and "Traceback" not in err
