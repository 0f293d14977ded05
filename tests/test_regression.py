"""Regression: every built-in deformer's result on every sample case matches its stored reference.

The project checks itself with the public tool (``igl_face.testing.assert_matches_reference``,
the format of ``igl_face.deform.reference``): one reference per case, ``tests/references/CASE.json``,
holding every built-in method's parameters, status and float32 vertices. A result that moved by
more than the reference's tolerance (1e-6 of the bounding-box diagonal), or a method that no
longer applies (or now does), fails with the method and the distance. References are rewritten
only on purpose, after a change meant to alter results::

    python -m pytest tests/test_regression.py --igl-face-update-references

and ``tests/references/`` committed. The cases are the project's own (sample meshes and an
analytic morphable model). The shared data's cases (libigl's knight and bust, the Surrey Face
Model's smile) are checked too, with references that keep only a sketch of each result (a random
projection, ``store="sketch"``): a distance over all vertices, and nothing that gives back a mesh
whose licence forbids copying it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from igl_face import Handles, Mesh, load_mesh, registry
from igl_face.testing import assert_matches_reference

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
REFERENCES = HERE / "references"


def toy_face_model():
    """An analytic morphable model on an 11 x 11 grid: 6 identity modes, 3 bounded blendshapes."""
    from igl_face.fitting.model import MorphableModel

    s = 11
    u, v = np.meshgrid(np.linspace(-1, 1, s), np.linspace(-1, 1, s), indexing="ij")
    u, v = u.ravel(), v.ravel()
    mean = np.c_[60 * u, 80 * v, 30 * np.cos(1.2 * u) * np.cos(0.9 * v)]
    idx = np.arange(s * s).reshape(s, s)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    F = np.r_[np.c_[a, b, d], np.c_[a, d, c]]

    def field(fx, fy, fz):
        return np.c_[fx, fy, fz].ravel()

    ident = np.stack([
        field(8 * u, 0 * u, 0 * u), field(0 * u, 10 * v, 0 * u), field(0 * u, 0 * u, 6 * np.cos(2 * u)),
        field(3 * u * v, 0 * u, 3 * v), field(0 * u, 4 * np.sin(2 * u), 0 * u),
        field(0 * u, 0 * u, 5 * np.exp(-4 * (u**2 + v**2))),
    ], axis=1)
    expr = np.stack([
        field(0 * u, 6 * np.exp(-6 * ((u - 0.3) ** 2 + (v + 0.4) ** 2)), 0 * u),
        field(0 * u, 6 * np.exp(-6 * ((u + 0.3) ** 2 + (v + 0.4) ** 2)), 0 * u),
        field(0 * u, 0 * u, 8 * np.exp(-8 * (v - 0.4) ** 2)),
    ], axis=1)
    return MorphableModel(
        mean=mean, identity_basis=ident, identity_std=np.ones(6), expression_basis=expr,
        expression_kind="blendshapes", faces=F, landmark_vertices=np.full(68, -1),
        contour_right=np.zeros(0, np.int64), contour_left=np.zeros(0, np.int64), name="toy-face",
    )


def toy_face_case() -> tuple[Mesh, Handles]:
    """The toy model's mean face, four corner handles fixed and one surface point dragged."""
    mesh = toy_face_model().mesh()
    vh = Handles.at_rest(mesh.V, [0, 10, 110, 120])
    sh = Handles.from_surface_points(mesh.F, [96], [[0.2, 0.5, 0.3]], np.zeros((1, 3)))
    vertices = np.r_[vh.vertex_ids, sh.vertex_ids]
    bary = np.r_[vh.bary, sh.bary]
    rest = Handles(vertices, bary, np.zeros((5, 3))).points(mesh.V)
    moves = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [4.0, 5.0, 3.0]])
    return mesh, Handles(vertices, bary, rest + moves, groups=[0, 0, 0, 0, 1])


def sample_case(name: str) -> tuple[Mesh, Handles]:
    mesh = load_mesh(ROOT / "meshes" / f"{name}.obj")
    return mesh, Handles.load(ROOT / "meshes" / f"{name}-handles.json", mesh.V, mesh.F)


CASES = {
    "bar": lambda: sample_case("bar"),
    "plane": lambda: sample_case("plane"),
    "sphere": lambda: sample_case("sphere"),
    "bumpy": lambda: sample_case("bumpy"),
    "toy-face": toy_face_case,
}


def shared_case(name: str) -> tuple[Mesh, Handles]:
    from conftest import data_path

    from igl_face.deform.cases import libigl_setup, model_face_setup

    if name == "sfm-smile":
        data_path("sfm/sfm_shape_3448.bin")
        return model_face_setup("sfm")
    data_path("meshes/decimated-knight.off")
    return libigl_setup(name)


SHARED_CASES = ("knight", "bust", "sfm-smile")


PLAIN_ARAP = "arap@acceleration=none,iterations=10,energy_tolerance=none"
"""ARAP as a fixed number of plain local/global iterations: its default (L-BFGS until the energy
settles) stops by a decision that the last bit of a CPU's rounding can move by an iteration, and
one iteration near convergence moves a vertex by about the reference tolerance; ten plain
iterations make no decision. The default's convergence is tested in test_deform_arap.py."""


def builtin_methods() -> list[str]:
    """The registered deformers that ship with igl-face (third-party ones have no references)."""
    names = [n for n in registry.names("deformer")
             if registry.get("deformer", n).__module__.startswith("igl_face_plugins.")]
    return [PLAIN_ARAP if n == "arap" else n for n in names]


@pytest.mark.parametrize("case", list(CASES))
def test_results_match_references(case):
    mesh, handles = CASES[case]()
    report = assert_matches_reference(mesh, handles, REFERENCES / f"{case}.json", methods=builtin_methods(),
                                      case=case)
    assert report.results, f"no built-in method applies to {case}"


@pytest.mark.needs_data
@pytest.mark.parametrize("case", SHARED_CASES)
def test_shared_data_results_match_sketched_references(case):
    mesh, handles = shared_case(case)
    report = assert_matches_reference(mesh, handles, REFERENCES / f"{case}.json", methods=builtin_methods(),
                                      case=case, store="sketch")
    assert report.results, f"no built-in method applies to {case}"


def test_shared_data_references_hold_no_vertices():
    import json

    for case in SHARED_CASES:
        path = REFERENCES / f"{case}.json"
        if path.exists():
            doc = json.loads(path.read_text())
            assert all("vertices" not in e for e in doc["methods"].values()), f"{case} stores vertices"


def test_references_are_small():
    total = sum(p.stat().st_size for p in REFERENCES.rglob("*") if p.is_file())
    assert total < 2 * 1024 * 1024, f"tests/references holds {total / 1e6:.2f} MB"
