"""Handle files: libigl selections, JSON round trips, errors naming the file, moving groups."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import data_path

from igl_face import Handles, load_mesh
from igl_face.deform import handles_io as hio
from igl_face.errors import HandleError
from igl_face.mesh.transform import rigid_transform, rotation_vector_matrix

V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0]], float)
F = np.array([[0, 1, 2], [1, 3, 2], [1, 4, 3]])


def _json(tmp_path, doc, name="h.json"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def test_dmat_knight_labels():
    mesh = load_mesh(data_path("meshes/decimated-knight.off"))
    sel = data_path("meshes/decimated-knight-selection.dmat")
    tokens = sel.read_text().split()
    labels = np.array(tokens[2:], float).astype(int)
    assert tokens[:2] == ["1", str(mesh.n_vertices)]
    h = Handles.load(sel, mesh.V, mesh.F)
    assert np.array_equal(h.indices, np.flatnonzero(labels >= 0))
    assert np.array_equal(h.groups, labels[labels >= 0])
    assert sorted(set(h.groups.tolist())) == [0, 1, 2]
    assert np.array_equal(h.targets, mesh.V[h.indices]) and h.hard


def test_dmat_errors(tmp_path):
    cases = {
        "short.dmat": "1 5\n0\n1\n",
        "bad_header.dmat": "one five\n",
        "labels.dmat": "1 5\n0\n-1\n0.5\n1\n1\n",
        "wrong_rows.dmat": "1 4\n0\n-1\n1\n1\n",
        "none.dmat": "1 5\n-1\n-1\n-1\n-1\n-1\n",
        "two_cols.dmat": "2 5\n" + "0\n" * 10,
        "binary.dmat": "0 0\n1 5\n",
        "empty.dmat": "",
    }
    for name, text in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(HandleError, match=name.replace(".", r"\.")):
            hio.read(p, V, F)


def test_read_dmat_matrix_column_major(tmp_path):
    p = tmp_path / "m.dmat"
    p.write_text("2 3\n1\n2\n3\n4\n5\n6\n")
    assert np.array_equal(hio.read_dmat(p), [[1, 4], [2, 5], [3, 6]])


def test_json_list_form(tmp_path):
    doc = {"handles": [
        {"vertex": 4, "target": [2, 0, 1], "group": 2},
        {"face": 1, "bary": [0.25, 0.25, 0.5], "target": [0.5, 0.5, 1.0], "group": 1},
        {"vertex": 0},
    ]}
    h = hio.read(_json(tmp_path, doc), V, F)
    assert h.k == 3 and h.hard
    assert np.array_equal(h.vertex_ids, [[4, 4, 4], [1, 3, 2], [0, 0, 0]])
    assert np.array_equal(h.targets, [[2, 0, 1], [0.5, 0.5, 1.0], [0, 0, 0]])
    assert np.array_equal(h.groups, [2, 1, 0])
    assert np.allclose(h.points(V)[1], 0.25 * V[1] + 0.25 * V[3] + 0.5 * V[2])


def test_json_compact_form_defaults_to_rest(tmp_path):
    h = hio.read(_json(tmp_path, {"vertices": [3, 1], "weights": [1.0, 2.5]}), V, F)
    assert np.array_equal(h.indices, [3, 1]) and np.array_equal(h.targets, V[[3, 1]])
    assert np.array_equal(h.weights, [1.0, 2.5]) and not h.hard


def test_json_round_trip(tmp_path):
    h = Handles(
        np.array([[4, 4, 4], [1, 3, 2], [0, 1, 4]]),
        np.array([[1, 0, 0], [0.1, 0.2, 0.7], [1 / 3, 1 / 3, 1 / 3]]),
        np.array([[0.1, -0.2, np.pi], [1, 2, 3], [1e-17, 0, 0]]),
        np.array([1.0, 0.3, 7.0]),
        np.array([0, 5, 1]),
    )
    for Fw, form in ((F, '"face": 1'), (None, '"vertices"')):
        p = tmp_path / "out.json"
        hio.write(p, h, Fw)
        assert form in p.read_text()
        back = hio.read(p, V, F)
        for a in ("vertex_ids", "bary", "targets", "weights", "groups"):
            assert np.array_equal(getattr(back, a), getattr(h, a)), a


def test_json_errors_name_the_file(tmp_path):
    bad = {
        "notjson.json": "{nope",
        "nan.json": '{"vertices": [1], "targets": [[NaN, 0, 0]]}',
        "range.json": {"vertices": [0, 9]},
        "dup.json": {"vertices": [1, 1]},
        "dup_list.json": {"handles": [{"vertex": 2}, {"vertex": 2, "target": [0, 0, 0]}]},
        "shape.json": {"vertices": [1], "targets": [[0, 0]]},
        "targets_len.json": {"vertices": [1, 2], "targets": [[0, 0, 0]]},
        "face_range.json": {"handles": [{"face": 3, "bary": [1, 0, 0]}]},
        "bary.json": {"handles": [{"face": 0, "bary": [0.5, 0.6, 0.1]}]},
        "mixed_weights.json": {"handles": [{"vertex": 0, "weight": 1}, {"vertex": 1}]},
        "neg_weight.json": {"vertices": [0], "weights": [-1]},
        "float_index.json": {"vertices": [1.5]},
        "empty.json": {"handles": []},
        "unknown_key.json": {"handles": [{"vertx": 1}]},
        "list.json": [1, 2],
        "group.json": {"handles": [{"vertex": 0, "group": "a"}]},
    }
    for name, doc in bad.items():
        p = _json(tmp_path, doc, name)
        with pytest.raises(HandleError) as exc:
            hio.read(p, V, F)
        assert name in str(exc.value), (name, str(exc.value))
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(HandleError, match=r"bin\.json"):
        hio.read(tmp_path / "bin.json", V, F)
    with pytest.raises(HandleError, match="unknown handle file format"):
        hio.read(tmp_path / "x.txt", V, F)


def test_move_groups_rigidly():
    h = Handles.at_rest(V, [0, 1, 3, 4], groups=[0, 1, 1, 2])
    T = rigid_transform(axis=(0, 0, 1), angle=np.pi / 2, center=(1, 0, 0), translation=(0, 0, 1))
    moved = h.transformed(V, {1: T})
    assert np.array_equal(h.targets, V[[0, 1, 3, 4]])  # the input is unchanged
    assert np.allclose(moved.targets[[0, 3]], V[[0, 4]])
    assert np.allclose(moved.targets[1], [1, 0, 1])  # the rotation centre stays, then translates
    assert np.allclose(moved.targets[2], [0, 0, 1])  # (1,1,0) turned 90 degrees about (1,0,0), lifted
    d0 = np.linalg.norm(h.targets[1] - h.targets[2])
    assert np.isclose(np.linalg.norm(moved.targets[1] - moved.targets[2]), d0)
    again = moved.transformed(V, {1: T}, from_targets=True)
    assert np.allclose(again.targets[2], [1, -1, 2])
    with pytest.raises(HandleError, match="no handle is in group 7"):
        h.transformed(V, {7: T})
    with pytest.raises(HandleError, match=r"\(4,4\)"):
        h.transformed(V, {1: np.eye(3)})


def test_translate_groups_and_save(tmp_path):
    h = Handles.at_rest(V, [0, 1, 3, 4], groups=[0, 1, 1, 2])
    moved = h.translated({1: [0, 0, 2], -1: [1, 0, 0]})
    assert np.allclose(moved.targets - h.targets, [[1, 0, 0], [0, 0, 2], [0, 0, 2], [1, 0, 0]])
    with pytest.raises(HandleError, match="no handle is in group 5"):
        h.translated({5: [0, 0, 1]})
    moved.save(tmp_path / "h.json")
    back = Handles.load(tmp_path / "h.json", V, F)
    assert np.array_equal(back.targets, moved.targets) and np.array_equal(back.groups, moved.groups)
    assert "Handles(k=4" in repr(back) and len(repr(back)) < 120


def test_rotation_vector_matrix_is_rodrigues():
    rng = np.random.default_rng(3)
    for _ in range(5):
        w = rng.normal(size=3)
        R = rotation_vector_matrix(w)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14) and np.isclose(np.linalg.det(R), 1)
        assert np.allclose(R @ w, w)  # the axis stays
        u = np.cross(w, [1.0, 0.0, 0.0])
        cos = (R @ u) @ u / (u @ u)
        assert np.isclose(cos, np.cos(np.linalg.norm(w)))
    assert np.allclose(rotation_vector_matrix([1e-14, 0, 0]), np.eye(3))


def test_handle_files_carry_and_check_their_format_and_version(tmp_path):
    h = Handles.at_rest(V, [0, 1])
    p = tmp_path / "h.json"
    h.save(p)
    doc = json.loads(p.read_text())
    assert doc["format"] == "igl-face-handles" and doc["version"] == 1
    for key, value, message in [("version", 2, "version 2 is not supported"),
                                ("format", "igl-face-fit", "is not a handle file")]:
        bad = dict(doc, **{key: value})
        p.write_text(json.dumps(bad))
        with pytest.raises(HandleError, match=message):
            Handles.load(p, V, F)
