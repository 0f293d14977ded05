"""Mesh files: exact round trips in every format, the forms each reader accepts, Mesh immutability."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

from igl_face import Mesh, load_mesh, save_mesh
from igl_face.errors import MeshError
from igl_face.mesh import io as meshio


def grid(n: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy grid with awkward coordinates (negative, tiny, many digits)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    V = np.c_[x.ravel(), y.ravel(), rng.normal(size=n * n) * 1e-3]
    V[0] = [-0.0, 1e-300, 123456789.123456789]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel()
    return V, np.r_[np.c_[a, b, c], np.c_[c, b, d]]


EXACT = [
    ("m.obj", {}), ("m.off", {}), ("m.ply", {}), ("m.ply", {"binary": False}),
    ("m.ply", {"byteorder": ">"}), ("M.PLY", {}),
]


@pytest.mark.parametrize(("name", "kw"), EXACT, ids=[f"{n}-{k}" for n, k in EXACT])
def test_round_trip_exact(tmp_path, name, kw):
    V, F = grid()
    meshio.write(tmp_path / name, V, F, **kw)
    V2, F2 = meshio.read(tmp_path / name)
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    assert np.array_equal(V2, V) and np.array_equal(F2, F)


@pytest.mark.parametrize("binary", [True, False])
def test_stl_round_trip_welds_the_soup(tmp_path, binary):
    V, F = grid()
    V = V.astype(np.float32).astype(np.float64)  # binary STL stores float32
    meshio.write(tmp_path / "m.stl", V, F, binary=binary)
    V2, F2 = meshio.read(tmp_path / "m.stl")
    assert len(V2) == len(V) and len(F2) == len(F)
    assert np.array_equal(V2[F2], V[F])  # same triangles, corners in order; vertices merged exactly


def test_stl_merges_only_exact_duplicates(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [1 + 1e-12, 0, 0]], float)
    F = np.array([[0, 1, 2], [1, 3, 2], [4, 3, 2]])
    meshio.write(tmp_path / "m.stl", V, F, binary=False)
    V2, F2 = meshio.read(tmp_path / "m.stl")
    assert len(V2) == 5
    assert np.array_equal(V2[F2], V[F])


def test_obj_forms(tmp_path):
    text = (
        "# comment\nmtllib x.mtl\no thing\nv 0 0 0\nv 1 0 0 1.0\nvt 0 0\nvn 0 0 1\n"
        "  v 0 1 0 0.5 0.5 0.5\ng grp\nusemtl m\ns off\n"
        "f 1/1/1 2/1/1 3/1/1\nv 1 1 0 # a comment\nf -3//1 -1//1 -2//1\n\tf 2 4 3 # another\nl 1 2\n"
    )
    p = tmp_path / "forms.obj"
    p.write_text(text)
    V, F = meshio.read(p)
    assert np.array_equal(V, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    assert np.array_equal(F, [[0, 1, 2], [1, 3, 2], [1, 3, 2]])


def test_obj_relative_indices_fast_path(tmp_path):
    p = tmp_path / "rel.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3 -1 -2\n")
    _, F = meshio.read(p)
    assert np.array_equal(F, [[0, 1, 2], [1, 3, 2]])


def test_off_forms(tmp_path):
    p = tmp_path / "c.off"
    p.write_text("COFF # colours\n\n3 1 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n# c\n0 1 0 0 0 255 255\n"
                 "3 0 1 2 128 128 128\n\n")
    V, F = meshio.read(p)
    assert np.array_equal(V, [[0, 0, 0], [1, 0, 0], [0, 1, 0]]) and np.array_equal(F, [[0, 1, 2]])
    q = tmp_path / "oneline.off"
    q.write_text("OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    assert np.array_equal(meshio.read(q)[1], [[0, 1, 2]])


def test_ply_with_extra_properties_and_elements(tmp_path):
    head = (
        "ply\nformat {fmt} 1.0\ncomment hi\nelement vertex 3\nproperty float nx\nproperty double x\n"
        "property double y\nproperty double z\nproperty uchar red\nelement face 1\n"
        "property uchar flags\nproperty list uchar uint vertex_index\nproperty float q\n"
        "element edge 1\nproperty int v1\nproperty int v2\nend_header\n"
    )
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.5]])
    p = tmp_path / "a.ply"
    p.write_text(head.format(fmt="ascii") + "9 0 0 0 1\n9 1 0 0 2\n9 0 1 0.5 3\n7 3 0 1 2 0.5\n0 1\n")
    Va, Fa = meshio.read(p)
    assert np.array_equal(Va, V) and np.array_equal(Fa, [[0, 1, 2]])
    vrec = np.zeros(3, [("nx", "<f4"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("r", "u1")])
    vrec["x"], vrec["y"], vrec["z"] = V.T
    frec = np.zeros(1, [("fl", "u1"), ("n", "u1"), ("i", "<u4", (3,)), ("q", "<f4")])
    frec["n"], frec["i"] = 3, [0, 1, 2]
    erec = np.zeros(1, [("a", "<i4"), ("b", "<i4")])
    q = tmp_path / "b.ply"
    q.write_bytes(head.format(fmt="binary_little_endian").encode() + vrec.tobytes() + frec.tobytes()
                  + erec.tobytes())
    Vb, Fb = meshio.read(q)
    assert np.array_equal(Vb, V) and np.array_equal(Fb, [[0, 1, 2]])


def test_write_refuses_bad_input(tmp_path):
    V, F = grid(4)
    with pytest.raises(MeshError, match="unknown mesh format"):
        meshio.write(tmp_path / "m.dae", V, F)
    with pytest.raises(MeshError, match=r"out of range|must lie in"):
        meshio.write(tmp_path / "m.obj", V, F + 100)
    assert not list(tmp_path.iterdir())


def test_write_is_atomic_on_error(tmp_path):
    V, F = grid(4)
    p = tmp_path / "m.obj"
    meshio.write(p, V, F)
    before = p.read_bytes()
    with pytest.raises(MeshError):
        meshio.write(p, V * np.nan, F)
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["m.obj"]


def test_shared_meshes_load(tmp_path):
    for name, nv in [("decimated-knight.off", 502), ("decimated-max.obj", 5272), ("face.obj", 25905),
                     ("bumpy.off", 1250)]:
        m = load_mesh(data_path(f"meshes/{name}"))
        assert m.n_vertices == nv and m.F.max() == nv - 1
        save_mesh(m, tmp_path / (name + ".ply"))
        m2 = load_mesh(tmp_path / (name + ".ply"))
        assert np.array_equal(m2.V, m.V) and np.array_equal(m2.F, m.F)


def test_mesh_is_immutable_and_copies():
    V, F = grid(4)
    V0, F0 = V.copy(), F.copy()
    m = Mesh(V, F)
    V[:] = 7
    F[:] = 0
    assert np.array_equal(m.V, V0) and np.array_equal(m.F, F0)
    with pytest.raises(ValueError):
        m.V[0, 0] = 1.0
    with pytest.raises(ValueError):
        m.F[0, 0] = 1
    with pytest.raises(AttributeError):
        m.V = V0  # type: ignore[misc]



def test_committed_samples_are_current(tmp_path):
    """meshes/ holds what the generators write, to the samples' stated tolerance (each file < 200 KB).

    Bit-for-bit equality cannot hold across CPUs and numpy builds (``exp``, ``sin`` differ in the last
    bit), so the files hold ``DIGITS`` significant digits and are compared within ``TOLERANCE`` times
    the bounding-box diagonal; faces, vertex indices and groups exactly."""
    from pathlib import Path

    from igl_face.mesh.samples import same_sample, write_samples

    repo = Path(__file__).resolve().parent.parent / "meshes"
    written = write_samples(tmp_path)
    assert sorted(p.name for p in written) == sorted(
        p.name for p in repo.iterdir() if p.suffix in (".obj", ".json"))
    for p in written:
        assert p.stat().st_size < 200_000, p.name
        diff = same_sample(repo / p.name, p)
        assert diff is None, f"meshes/{p.name} is stale ({diff}): rerun python meshes/make_samples.py"


def test_sample_files_are_rounded(tmp_path):
    """Every coordinate written has at most DIGITS significant digits, so last-bit noise stays out."""
    import re

    from igl_face.mesh.samples import DIGITS, write_samples

    for p in write_samples(tmp_path):
        numbers = re.findall(r"-?\d+\.\d*(?:e[-+]?\d+)?", p.read_text())
        assert numbers, p.name
        longest = max(len(re.sub(r"e.*|[-.]", "", x).lstrip("0")) for x in numbers)
        assert longest <= DIGITS, (p.name, longest)


def test_a_stale_sample_is_caught(tmp_path):
    """``same_sample`` accepts last-digit noise but not a changed coordinate, face or group."""
    import json

    from igl_face.mesh.samples import TOLERANCE, same_sample, write_samples

    a, b = tmp_path / "a", tmp_path / "b"
    write_samples(a)
    write_samples(b)
    assert same_sample(a / "bumpy.obj", b / "bumpy.obj") is None
    V, F = meshio.read(a / "bumpy.obj")
    noisy = V * (1 + 4e-16)  # a few ulps, as another CPU's exp gives
    meshio.write(b / "bumpy.obj", noisy, F)
    assert same_sample(a / "bumpy.obj", b / "bumpy.obj") is None
    moved = V.copy()
    moved[100, 2] += 100 * TOLERANCE * 3  # diagonal of bumpy is about 3
    meshio.write(b / "bumpy.obj", moved, F)
    assert "moved by" in same_sample(a / "bumpy.obj", b / "bumpy.obj")
    meshio.write(b / "bumpy.obj", V, F[:, [0, 2, 1]])
    assert "faces differ" in same_sample(a / "bumpy.obj", b / "bumpy.obj")
    doc = json.loads((a / "bar-handles.json").read_text())
    doc["handles"][-1]["group"] = 0
    (b / "bar-handles.json").write_text(json.dumps(doc))
    assert "JSON differs at /handles/" in same_sample(a / "bar-handles.json", b / "bar-handles.json")
    doc = json.loads((a / "bar-handles.json").read_text())
    doc["handles"][-1]["target"][0] += 1e-6
    (b / "bar-handles.json").write_text(json.dumps(doc))
    assert "moved by" in same_sample(a / "bar-handles.json", b / "bar-handles.json")


def test_sample_drags_are_what_they_say():
    from igl_face.mesh.samples import TOLERANCE, sample, sample_path
    from igl_face.mesh.topology import mesh_info

    mesh, h = sample("bar")
    assert 2000 <= mesh.n_vertices <= 5000 and mesh_info(mesh)["closed"]
    rest = h.points(mesh.V)
    fixed, end = h.groups == 0, h.groups == 1
    assert np.array_equal(h.targets[fixed], rest[fixed]) and np.allclose(rest[fixed, 0], -2)
    # the moved end is a rigid motion of the rest end: 45 degrees of twist composed with 20 of bend
    P, Q = rest[end] - rest[end].mean(0), h.targets[end] - h.targets[end].mean(0)
    U, _, Wt = np.linalg.svd(P.T @ Q)
    d = np.sign(np.linalg.det(Wt.T @ U.T))  # the end is planar: exclude the reflection
    R = Wt.T @ np.diag([1, 1, d]) @ U.T
    assert np.allclose(Q, P @ R.T, atol=1e-12)
    angle = np.degrees(np.arccos((np.trace(R) - 1) / 2))
    assert np.isclose(angle, 2 * np.degrees(np.arccos(np.cos(np.radians(22.5)) * np.cos(np.radians(10)))))
    for name in ("plane", "sphere", "bumpy"):
        m, hh = sample(name)
        assert (np.linalg.norm(hh.targets - hh.points(m.V), axis=1) > 0).any()
        assert set(hh.groups.tolist()) == {0, 1}
        loaded = load_mesh(sample_path(name))  # the committed file: rounded, maybe on another CPU
        diag = np.linalg.norm(m.V.max(0) - m.V.min(0))
        assert np.array_equal(loaded.F, m.F)
        assert np.abs(loaded.V - m.V).max() <= TOLERANCE * diag


def test_binary_ply_with_constant_length_lists(tmp_path):
    """Per-face texture coordinates (a second list, six floats a face, as MeshLab writes) are skipped."""
    head = (b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
            b"property list uchar float texcoord\nend_header\n")
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], ">f4")
    frec = np.zeros(2, [("n", "u1"), ("i", ">i4", (3,)), ("m", "u1"), ("t", ">f4", (6,))])
    frec["n"], frec["m"], frec["i"] = 3, 6, [[0, 1, 2], [2, 1, 0]]
    p = tmp_path / "tex.ply"
    p.write_bytes(head + V.tobytes() + frec.tobytes())
    V2, F2 = meshio.read(p)
    assert np.array_equal(V2, V) and np.array_equal(F2, [[0, 1, 2], [2, 1, 0]])
    frec["m"][1] = 4
    p.write_bytes(head + V.tobytes() + frec.tobytes())
    with pytest.raises(MeshError, match=r"texcoord.*changes length"):
        meshio.read(p)


def test_with_vertices_keeps_a_model_instance_only_while_it_is_one():
    from igl_face.testing.fitting import check_model

    model = check_model()
    mesh = model.mesh(np.linspace(-1, 1, model.n_identity))
    same = mesh.with_vertices(np.array(mesh.V))
    assert same.instance is mesh.instance
    moved = mesh.with_vertices(mesh.V + 1.0)
    assert moved.instance is None
    other = model.instance(np.zeros(model.n_identity))
    assert mesh.with_vertices(other.vertices, instance=other).instance is other
    with pytest.raises(MeshError, match="instance's shape is not V"):
        mesh.with_vertices(mesh.V + 1.0, instance=other)
