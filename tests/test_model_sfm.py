"""The Surrey Face Model loader: agreement with eos, the landmark mapping, and bad files."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from conftest import data_path
from igl_face_plugins import model_sfm
from igl_face_plugins.model_sfm import REQUIRED_FILES, load_sfm, read_eos_blendshapes, read_eos_model

import igl_face
from igl_face.errors import ModelError
from igl_face.fitting.model_io import clear_model_cache, load_model

eos = pytest.importorskip("eos")


@pytest.fixture(scope="module")
def sfm_dir():
    return data_path("sfm")


@pytest.fixture(scope="module")
def sfm(sfm_dir):
    return load_sfm(sfm_dir)


@pytest.fixture(scope="module")
def eos_model(sfm_dir):
    return eos.morphablemodel.load_model(str(sfm_dir / "sfm_shape_3448.bin"))


@pytest.fixture
def sfm_copy(sfm_dir, tmp_path):
    d = tmp_path / "sfm"
    d.mkdir()
    for f in REQUIRED_FILES:
        shutil.copy(sfm_dir / f, d / f)
    return d


def test_shapes_and_metadata(sfm):
    assert sfm.n_vertices == 3448 and sfm.n_identity == 63 and sfm.n_expression == 6
    assert sfm.faces.shape == (6736, 3) and sfm.faces.dtype == np.int64
    assert sfm.identity_basis.shape == (3 * 3448, 63)
    assert sfm.expression_kind == "blendshapes"
    assert sfm.expression_names == ("anger", "disgust", "fear", "happiness", "sadness", "surprise")
    assert np.all(sfm.expression_bounds[:, 0] == 0) and np.all(np.isinf(sfm.expression_bounds[:, 1]))
    assert np.all(np.diff(sfm.identity_std) <= 0)  # PCA order: decreasing variance


def test_matches_eos(sfm, eos_model):
    shape = eos_model.get_shape_model()
    np.testing.assert_allclose(sfm.mean.ravel(), shape.get_mean(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(sfm.identity_std ** 2, shape.get_eigenvalues(), rtol=1e-6)
    rescaled = np.asarray(shape.get_rescaled_pca_basis())
    np.testing.assert_allclose(sfm.identity_basis, rescaled, rtol=1e-5, atol=1e-5 * np.abs(rescaled).max())
    ortho = sfm.identity_basis / sfm.identity_std
    np.testing.assert_allclose(ortho.T @ ortho, np.eye(63), atol=1e-5)
    np.testing.assert_array_equal(sfm.faces, np.asarray(shape.get_triangle_list()))


def test_shape_equals_eos_draw_sample(sfm, eos_model):
    rng = np.random.default_rng(3)
    for _ in range(3):
        a = rng.standard_normal(63).astype(np.float32).astype(np.float64)
        ref = np.asarray(eos_model.get_shape_model().draw_sample(a.tolist())).reshape(-1, 3)
        np.testing.assert_allclose(sfm.shape(a), ref, atol=1e-3)  # eos works in float32, values ~100 mm


def test_blendshapes_match_eos(sfm, sfm_dir, eos_model):
    bs = eos.morphablemodel.load_blendshapes(str(sfm_dir / "expression_blendshapes_3448.bin"))
    assert tuple(b.name for b in bs) == sfm.expression_names
    for k, b in enumerate(bs):
        np.testing.assert_array_equal(sfm.expression_basis[:, k], np.asarray(b.deformation, np.float64))
    full = eos.morphablemodel.MorphableModel(eos_model.get_shape_model(), bs, eos_model.get_color_model())
    a = np.linspace(-1, 1, 63)
    e = np.array([0.0, 0.5, 0.0, 1.0, 0.25, 0.0])
    ref = np.array(full.draw_sample(a.tolist(), e.tolist(), []).vertices)
    np.testing.assert_allclose(sfm.shape(a, e), ref, atol=1e-3)


def test_landmark_mapping(sfm):
    lm = sfm.landmark_vertices
    assert lm.shape == (68,)
    assert lm[8] == 33 and lm[36] == 177 and lm[45] == 610 and lm[30] == 114  # chin, eye corners, nose tip
    assert np.all(lm[np.r_[0:8, 9:17]] == -1)  # the contour has no fixed vertex
    assert lm[60] == -1 and lm[64] == -1  # inner mouth corners are not defined
    assert np.count_nonzero(lm >= 0) == 50


def test_contour_sides_follow_ibug(sfm):
    """ibug 1-8 (contour_right) lie on the face's right: the side of its right eye (ibug 37), x < 0."""
    V = sfm.mean
    assert V[sfm.landmark_vertices[36], 0] < 0 < V[sfm.landmark_vertices[45], 0]
    assert np.all(V[sfm.contour_right, 0] < 0) and np.all(V[sfm.contour_left, 0] > 0)
    assert sfm.contour_right.size == sfm.contour_left.size == 17


def test_no_expressions(sfm_dir):
    m = load_sfm(sfm_dir, expressions=False)
    assert m.n_expression == 0 and m.shape().shape == (3448, 3)


def test_load_model_registry_cache_and_mtime(sfm_copy):
    import os

    clear_model_cache()
    a = load_model("sfm", path=str(sfm_copy))
    assert load_model("sfm", path=str(sfm_copy)) is a
    f = sfm_copy / "ibug_to_sfm.txt"
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    b = load_model("sfm", path=str(sfm_copy))
    assert b is not a and np.array_equal(a.mean, b.mean)
    assert igl_face.load_model is load_model


def test_plugin_conformance():
    from igl_face.testing import check_plugin

    check_plugin("model", "sfm")


def test_missing_data_says_how_to_get_it(tmp_path, monkeypatch):
    monkeypatch.setenv("IGL_FACE_DATA", str(tmp_path / "nothing"))
    monkeypatch.setenv("IGL_FACE_CACHE", str(tmp_path / "cache"))
    clear_model_cache()
    with pytest.raises(ModelError, match=r"IGL_FACE_DATA.*igl-face fetch-model sfm"):
        load_model("sfm")
    with pytest.raises(ModelError, match="fetch-model"):
        load_model("sfm", path=str(tmp_path / "nowhere"))


def test_missing_one_file(sfm_copy):
    (sfm_copy / "sfm_model_contours.json").unlink()
    with pytest.raises(ModelError, match=r"sfm_model_contours\.json: file not found"):
        load_sfm(sfm_copy)


# ---- corrupted files ----------------------------------------------------------------------------
def test_truncated_shape_file_at_many_offsets(sfm_dir, tmp_path):
    data = (sfm_dir / "sfm_shape_3448.bin").read_bytes()
    cuts = sorted({0, 1, 3, 4, 7, 8, 11, 12, 100, 41383, 41384, 41388, 41392, 2_000_000,
                   len(data) - 55177, len(data) - 55176, len(data) - 8, len(data) - 1,
                   *np.random.default_rng(0).integers(0, len(data), 20).tolist()})
    p = tmp_path / "cut.bin"
    for c in cuts:
        p.write_bytes(data[:c])
        with pytest.raises(ModelError, match=r"cut\.bin: truncated") as exc:
            read_eos_model(p)
        assert "while reading" in str(exc.value)


def test_truncated_blendshapes(sfm_dir, tmp_path):
    data = (sfm_dir / "expression_blendshapes_3448.bin").read_bytes()
    p = tmp_path / "bs.bin"
    for c in (0, 5, 8, 16, 20, 30, 1000, len(data) - 1):
        p.write_bytes(data[:c])
        with pytest.raises(ModelError, match=r"bs\.bin: truncated"):
            read_eos_blendshapes(p)


def test_trailing_bytes(sfm_dir, tmp_path):
    p = tmp_path / "long.bin"
    p.write_bytes((sfm_dir / "sfm_shape_3448.bin").read_bytes() + b"\0\0\0")
    with pytest.raises(ModelError, match="3 unexpected bytes"):
        read_eos_model(p)


@pytest.mark.parametrize(
    "offset,value,match",
    [
        (0, b"\x09\0\0\0", "unknown eos model format version 9"),
        (4, b"\xff\xff\xff\x7f", "claims"),  # mean rows: huge
        (4, b"\xff\xff\xff\xff", "negative size"),
        (8, b"\x02\0\0\0", "column vector"),
        (12, b"\0\0\xc0\x7f", "NaN"),  # first mean value
    ],
)
def test_corrupted_fields(sfm_copy, offset, value, match):
    p = sfm_copy / "sfm_shape_3448.bin"
    data = bytearray(p.read_bytes())
    data[offset:offset + len(value)] = value
    p.write_bytes(bytes(data))
    with pytest.raises(ModelError, match=match):
        load_sfm(sfm_copy)


def test_random_byte_flips_never_crash(sfm_dir, tmp_path):
    """Flipped bytes anywhere give a ModelError or a loadable model, never another exception."""
    data = (sfm_dir / "sfm_shape_3448.bin").read_bytes()
    n_struct = 0
    rng = np.random.default_rng(1)
    header_offsets = [0, 1, 2, 3, 4, 5, 8, 9, 41388, 41392, 2648084, 2648088, 2648344, 2648352,
                      2729184, 2729190, 2729200, 2729216]
    offsets = header_offsets + rng.integers(0, len(data), 40).tolist()
    p = tmp_path / "flip.bin"
    for off in offsets:
        b = bytearray(data)
        b[off] ^= 0xFF
        p.write_bytes(bytes(b))
        try:
            read_eos_model(p)
        except ModelError as exc:
            assert "flip.bin" in str(exc)
            n_struct += 1
    assert n_struct >= 10


def test_truncated_via_load_model(sfm_copy):
    p = sfm_copy / "expression_blendshapes_3448.bin"
    p.write_bytes(p.read_bytes()[:1234])
    clear_model_cache()
    with pytest.raises(ModelError, match=r"expression_blendshapes_3448\.bin: truncated at byte"):
        load_model("sfm", path=str(sfm_copy))


def test_mismatched_mapping(sfm_copy):
    f = sfm_copy / "ibug_to_sfm.txt"
    f.write_text(f.read_text().replace("9 =    33", "9 =  9999"))
    with pytest.raises(ModelError, match=r"ibug_to_sfm.txt: landmark 9 maps to vertex 9999.*3448"):
        load_sfm(sfm_copy)


def test_mapping_not_toml(sfm_copy):
    (sfm_copy / "ibug_to_sfm.txt").write_text("landmarkMappings\n{\n 9 33\n}\n")
    with pytest.raises(ModelError, match=r"ibug_to_sfm\.txt: not a valid TOML"):
        load_sfm(sfm_copy)


def test_mapping_bad_landmark_number(sfm_copy):
    f = sfm_copy / "ibug_to_sfm.txt"
    f.write_text(f.read_text().replace("68 =   404", "69 =   404"))
    with pytest.raises(ModelError, match="landmark '69' is not an ibug number"):
        load_sfm(sfm_copy)


def test_bad_contours(sfm_copy):
    f = sfm_copy / "sfm_model_contours.json"
    f.write_text('{"model_contour": {"right_contour": [1, 2]}}')
    with pytest.raises(ModelError, match=r"sfm_model_contours\.json: not an eos model contour file"):
        load_sfm(sfm_copy)
    f.write_text('{"model_contour": {"right_contour": [1, 5000], "left_contour": [3]}}')
    with pytest.raises(ModelError, match=r"right_contour must list vertex indices in \[0, 3448\)"):
        load_sfm(sfm_copy)
    f.write_text("{not json")
    with pytest.raises(ModelError, match="not an eos model contour file"):
        load_sfm(sfm_copy)


def test_blendshapes_of_another_model(sfm_copy):
    names = [b"a", b"b"]
    body = len(names).to_bytes(8, "little")
    for nm in names:
        body += len(nm).to_bytes(8, "little") + nm + (30).to_bytes(4, "little") + (1).to_bytes(4, "little")
        body += np.ones(30, "<f4").tobytes()
    (sfm_copy / "expression_blendshapes_3448.bin").write_bytes(body)
    with pytest.raises(ModelError, match="expressions have 10 vertices, the shape model 3448"):
        load_sfm(sfm_copy)


# ---- newer eos format versions, written by eos itself ------------------------------------------
def test_reads_eos_format_v4_with_blendshapes_and_landmarks(sfm_copy, eos_model, sfm):
    bs = eos.morphablemodel.load_blendshapes(str(sfm_copy / "expression_blendshapes_3448.bin"))
    m4 = eos.morphablemodel.MorphableModel(
        eos_model.get_shape_model(), bs, eos_model.get_color_model(), {"nose.tip": 114},
        eos_model.get_texture_coordinates(),
    )
    (sfm_copy / "expression_blendshapes_3448.bin").unlink()  # the embedded ones must be used
    eos.morphablemodel.save_model(m4, str(sfm_copy / "sfm_shape_3448.bin"))
    raw = read_eos_model(sfm_copy / "sfm_shape_3448.bin")
    assert raw["version"] == 4 and raw["landmarks"] == {"nose.tip": 114}
    assert raw["expression"][0] == "blendshapes" and raw["texcoords"].shape == (3448, 2)
    m = load_sfm(sfm_copy)
    np.testing.assert_array_equal(m.expression_basis, sfm.expression_basis)
    np.testing.assert_array_equal(m.identity_basis, sfm.identity_basis)
    assert m.expression_names == sfm.expression_names


def test_reads_eos_pca_expression_model(sfm_copy, eos_model):
    shape = eos_model.get_shape_model()
    ortho = np.asarray(shape.get_orthonormal_pca_basis())[:, 10:14]
    ev = np.array([4.0, 3.0, 2.0, 1.0], np.float32)
    offset = np.tile(np.array([0.0, 1.5, -0.5], np.float32), 3448)  # a non-zero expression mean
    expr = eos.morphablemodel.PcaModel(offset, ortho, ev, shape.get_triangle_list())
    mm = eos.morphablemodel.MorphableModel(shape, expr, eos_model.get_color_model())
    eos.morphablemodel.save_model(mm, str(sfm_copy / "sfm_shape_3448.bin"))
    m = load_sfm(sfm_copy)
    assert m.expression_kind == "pca" and m.n_expression == 4
    assert np.all(np.isinf(m.expression_bounds))
    e = np.array([0.5, -1.0, 0.0, 2.0])
    ref = np.array(mm.draw_sample([], e.tolist(), []).vertices)
    np.testing.assert_allclose(m.shape(None, e), ref, atol=1e-3)
    ref0 = np.array(mm.draw_sample([], [], []).vertices)
    np.testing.assert_allclose(m.shape(), ref0, atol=1e-3)
    np.testing.assert_allclose(load_sfm(sfm_copy, expressions=False).shape(), ref0, atol=1e-3)


def test_sfm_module_documents_its_format():
    assert "column-major" in model_sfm.__doc__ and "uint32" in model_sfm.__doc__


def test_blendshapes_of_different_lengths(sfm_copy):
    body = (2).to_bytes(8, "little")
    for nm, k in ((b"a", 30), (b"b", 33)):
        body += len(nm).to_bytes(8, "little") + nm + k.to_bytes(4, "little") + (1).to_bytes(4, "little")
        body += np.ones(k, "<f4").tobytes()
    (sfm_copy / "expression_blendshapes_3448.bin").write_bytes(body)
    with pytest.raises(ModelError, match=r"blendshapes of different lengths \[30, 33\]"):
        load_sfm(sfm_copy)
