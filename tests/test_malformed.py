"""A corpus of malformed mesh files: each raises one MeshError naming the file, never a crash."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from igl_face.errors import MeshError
from igl_face.mesh import io as meshio

ROOT = Path(__file__).resolve().parent.parent

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])

OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
OFF = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"


def _ply_head(fmt: str, nv: int = 4, nf: int = 4, vtype: str = "float", extra: str = "") -> bytes:
    return (
        f"ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty {vtype} x\nproperty {vtype} y\n"
        f"property {vtype} z\n{extra}element face {nf}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()


def _ply_bin(V=TET_V, F=TET_F, counts=None, bo="<", head_nv=None, head_nf=None) -> bytes:
    rec = np.zeros(len(F), dtype=[("n", "u1"), ("i", bo + "i4", (3,))])
    rec["n"] = 3 if counts is None else counts
    rec["i"] = F
    fmt = "binary_little_endian" if bo == "<" else "binary_big_endian"
    head = _ply_head(fmt, len(V) if head_nv is None else head_nv, len(F) if head_nf is None else head_nf)
    return head + np.asarray(V, bo + "f4").tobytes() + rec.tobytes()


def _stl_bin(T: np.ndarray, count: int | None = None) -> bytes:
    rec = np.zeros(len(T), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = T
    return b"\0" * 80 + np.uint32(len(T) if count is None else count).tobytes() + rec.tobytes()


def _stl_ascii(T: np.ndarray, loop_sizes=None, end: bool = True) -> bytes:
    out = ["solid x\n"]
    for k, tri in enumerate(T):
        n = 3 if loop_sizes is None else loop_sizes[k]
        out.append("facet normal 0 0 1\nouter loop\n")
        out += [f"vertex {p[0]} {p[1]} {p[2]}\n" for p in (list(tri) + [tri[0]] * 3)[:n]]
        out.append("endloop\nendfacet\n")
    if end:
        out.append("endsolid x\n")
    return "".join(out).encode()


PV = b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
PF = b"3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"


def corpus() -> dict[str, bytes]:
    """File name -> contents, one malformed file per entry."""
    rng = np.random.default_rng(7)
    garbage = rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()
    T = TET_V[TET_F]
    good_bin_ply = _ply_bin()
    c = {
        # OBJ
        "empty.obj": b"",
        "blank.obj": b"\n   \n\t\n",
        "no_faces.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\n",
        "no_vertices.obj": b"# nothing\nf 1 2 3\n",
        "nan.obj": OBJ.replace("v 1 0 0", "v nan 0 0").encode(),
        "inf.obj": OBJ.replace("v 0 1 0", "v 0 inf 0").encode(),
        "out_of_range.obj": OBJ.replace("f 2 3 4", "f 2 3 5").encode(),
        "zero_index.obj": OBJ.replace("f 1 3 2", "f 0 1 2").encode(),
        "quads_mixed.obj": (OBJ + "f 1 2 3 4\n").encode(),
        "two_vertex_face.obj": (OBJ + "f 1 2\n").encode(),
        "bad_float.obj": OBJ.replace("v 0 0 1", "v 0 0 1,5").encode(),
        "short_vertex.obj": OBJ.replace("v 0 0 1", "v 0 0").encode(),
        "relative_too_far.obj": (OBJ + "f -1 -2 -9\n").encode(),
        "float_index.obj": OBJ.replace("f 1 4 3", "f 1.5 4 3").encode(),
        "huge_index.obj": OBJ.replace("f 2 3 4", "f 2 3 99999999999999999999").encode(),
        "glued_index.obj": OBJ.replace("f 2 3 4", "f 2 3-4 1").encode(),
        "garbage_line.obj": OBJ.replace("f 2 3 4", "@@ 2 3 4").encode(),
        "binary_garbage.obj": garbage,
        "non_utf8.obj": OBJ.encode() + b"# caf\xe9 \xff\xfe\n",
        # OFF
        "empty.off": b"",
        "bad_header.off": OFF.replace("OFF", "OFX").encode(),
        "no_counts.off": b"OFF\n",
        "negative_count.off": b"OFF\n-4 4 0\n0 0 0\n",
        "truncated.off": OFF.encode()[: len(OFF) // 2],
        "counts_too_small.off": OFF.replace("4 4 0", "4 3 0").encode(),
        "counts_too_large.off": OFF.replace("4 4 0", "5 4 0").encode(),
        "quad.off": OFF.replace("3 1 2 3", "4 1 2 3 0").encode(),
        "nan.off": OFF.replace("1 0 0\n", "1 NaN 0\n").encode(),
        "out_of_range.off": OFF.replace("3 1 2 3", "3 1 2 4").encode(),
        "negative_index.off": OFF.replace("3 1 2 3", "3 1 -2 3").encode(),
        "hex_index.off": OFF.replace("3 1 2 3", "3 1 2 0x3").encode(),
        "binary_garbage.off": b"OFF\n" + garbage,
        # PLY
        "empty.ply": b"",
        "not_ply.ply": b"hello\n" + garbage,
        "no_end_header.ply": _ply_head("ascii")[:-11],
        "bad_format.ply": _ply_head("ascii").replace(b"ascii", b"binary_middle_endian"),
        "bad_property_type.ply": _ply_head("ascii").replace(b"property float y", b"property quad y"),
        "no_face_element.ply": b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n0 0 0\n",
        "no_xyz.ply": _ply_head("ascii").replace(b"property float z", b"property float w")
        + b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
        "ascii_truncated.ply": _ply_head("ascii") + b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n",
        "ascii_nan.ply": _ply_head("ascii") + PV.replace(b"1 0 0", b"1 nan 0") + PF,
        "ascii_quad.ply": _ply_head("ascii") + PV + PF.replace(b"3 1 2 3", b"4 1 2 3 0"),
        "ascii_extra_lines.ply": _ply_head("ascii")
        + b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n3 1 2 0\n",
        "ascii_short_vertex.ply": _ply_head("ascii") + b"0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n"
        b"3 0 3 2\n3 1 2 3\n",
        "binary_truncated.ply": good_bin_ply[:-7],
        "binary_count_too_large.ply": _ply_bin(head_nf=5),
        "binary_count_too_small.ply": _ply_bin(head_nf=3),
        "binary_vertex_count_wrong.ply": _ply_bin(head_nv=3),
        "binary_quad.ply": _ply_bin(counts=np.array([3, 3, 4, 3], np.uint8)),
        "binary_out_of_range.ply": _ply_bin(F=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 99]])),
        "binary_big_endian_garbage.ply": _ply_head("binary_big_endian") + garbage,
        "binary_nan.ply": _ply_bin(V=np.array([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0], [0, 0, 1]])),
        "nonascii_header.ply": _ply_head("ascii").replace(b"ply\n", b"ply\ncomment \xff\xfe\n", 1),
        # STL
        "empty.stl": b"",
        "tiny.stl": b"\x01\x02\x03",
        "binary_truncated.stl": _stl_bin(T)[:-10],
        "binary_count_wrong.stl": _stl_bin(T, count=7),
        "binary_zero_triangles.stl": _stl_bin(T[:0]),
        "binary_nan.stl": _stl_bin(np.where(np.arange(36).reshape(4, 3, 3) == 4, np.nan, T)),
        "binary_garbage.stl": garbage,
        "ascii_no_endsolid.stl": _stl_ascii(T, end=False),
        "ascii_truncated.stl": _stl_ascii(T)[:-40],
        "ascii_quad_loop.stl": _stl_ascii(T, loop_sizes=[3, 4, 3, 3]),
        "ascii_nan.stl": _stl_ascii(T).replace(b"vertex 1.0 0.0 0.0", b"vertex 1.0 nan 0.0", 1),
        "ascii_bad_number.stl": _stl_ascii(T).replace(b"vertex 1.0 0.0 0.0", b"vertex 1.0 x 0.0", 1),
        "ascii_no_facets.stl": b"solid x\nendsolid x\n",
        # other
        "unknown.xyz": OBJ.encode(),
        "no_extension": OBJ.encode(),
    }
    return c


def write_corpus(folder: Path) -> list[Path]:
    paths = []
    for name, data in corpus().items():
        p = folder / name
        p.write_bytes(data)
        paths.append(p)
    return paths


def test_corpus_is_large():
    assert len(corpus()) >= 30


def test_valid_references_load(tmp_path):
    """The files the corpus corrupts are themselves valid, so each failure is the corruption's."""
    for name, data in {
        "ok.obj": OBJ.encode(), "ok.off": OFF.encode(), "ok.ply": _ply_bin(),
        "okbe.ply": _ply_bin(bo=">"), "ok.stl": _stl_bin(TET_V[TET_F]), "oka.stl": _stl_ascii(TET_V[TET_F]),
        "oka.ply": _ply_head("ascii") + b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
    }.items():
        p = tmp_path / name
        p.write_bytes(data)
        V, F = meshio.read(p)
        assert np.array_equal(V[F], TET_V[TET_F]), name


@pytest.mark.parametrize("name", sorted(corpus()))
def test_malformed_raises_mesh_error(tmp_path, name):
    p = tmp_path / name
    p.write_bytes(corpus()[name])
    with pytest.raises(MeshError) as exc:
        meshio.read(p)
    msg = str(exc.value)
    assert name in msg
    assert "\n" not in msg and len(msg) < 400


def test_missing_and_directory(tmp_path):
    with pytest.raises(MeshError, match="cannot read"):
        meshio.read(tmp_path / "absent.obj")
    d = tmp_path / "folder.obj"
    d.mkdir()
    with pytest.raises(MeshError, match=r"folder\.obj"):
        meshio.read(d)


def test_messages_name_the_problem(tmp_path):
    expect = {
        "quads_mixed.obj": "faces must be triangles",
        "quad.off": "faces must be triangles",
        "binary_quad.ply": "faces must be triangles",
        "ascii_quad.ply": "faces must be triangles",
        "nan.obj": "non-finite",
        "truncated.off": "truncated",
        "binary_truncated.ply": "truncated",
        "counts_too_small.off": "wrong counts",
        "binary_count_too_small.ply": "wrong",
        "out_of_range.obj": "out of range",
        "non_utf8.obj": "UTF-8",
        "empty.stl": "empty",
        "binary_count_wrong.stl": "7 triangles",
        "unknown.xyz": "unknown mesh format",
    }
    for name, what in expect.items():
        p = tmp_path / name
        p.write_bytes(corpus()[name])
        with pytest.raises(MeshError, match=what):
            meshio.read(p)


def test_corpus_in_a_subprocess_never_aborts(tmp_path):
    """The loader survives the whole corpus in a fresh interpreter (no native reader can abort it)."""
    paths = write_corpus(tmp_path)
    code = (
        "import json, sys\n"
        "from igl_face.mesh import io as meshio\n"
        "from igl_face.errors import MeshError\n"
        "out = {}\n"
        "for p in sys.argv[1:]:\n"
        "    try:\n"
        "        meshio.read(p); out[p] = 'loaded'\n"
        "    except MeshError as e:\n"
        "        out[p] = 'MeshError: ' + str(e)\n"
        "print(json.dumps(out))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code, *map(str, paths)], capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert len(out) == len(paths)
    for p, res in out.items():
        assert res.startswith("MeshError: ") and Path(p).name in res, (p, res)
