"""Decimation: the face count reached, a valid fine -> coarse vertex map, handles carried across."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

from igl_face import load_mesh
from igl_face.errors import MeshError
from igl_face.mesh.cleanup import carry_handles
from igl_face.mesh.samples import sample
from igl_face.mesh.simplify import simplify_mesh
from igl_face.mesh.topology import mesh_info


@pytest.mark.parametrize("target", [500, 2000])
def test_target_faces_reached(target):
    mesh, _ = sample("bar")
    r = simplify_mesh(mesh, target_faces=target)
    assert abs(r.mesh.n_faces - target) <= 0.02 * target + 2
    info = mesh_info(r.mesh)
    assert info["closed"] and info["components"] == 1


def test_vertex_map_is_valid_and_local():
    mesh, _ = sample("bumpy")
    r = simplify_mesh(mesh, ratio=0.2)
    vm = r.vertex_map
    assert vm.shape == (mesh.n_vertices,) and vm.dtype == np.int64 and not vm.flags.writeable
    assert vm.min() >= 0 and vm.max() < r.mesh.n_vertices
    assert len(np.unique(vm)) == r.mesh.n_vertices  # every coarse vertex has fine vertices
    edge = np.median(np.linalg.norm(mesh.V[mesh.F[:, 0]] - mesh.V[mesh.F[:, 1]], axis=1))
    d = np.linalg.norm(r.mesh.V[vm] - mesh.V, axis=1)
    assert np.percentile(d, 95) < 6 * edge  # fine vertices land on nearby coarse vertices


def test_handles_carried_to_the_coarse_mesh():
    mesh, handles = sample("bar")
    r = simplify_mesh(mesh, ratio=0.25)
    c = carry_handles(handles, r.vertex_map, merge="first")
    assert 0 < c.k < handles.k
    assert set(c.groups.tolist()) == {0, 1}
    assert np.abs(c.points(r.mesh.V)[:, 0]).min() > 1.5  # still at the ends of the bar


def test_face_scan():
    mesh = load_mesh(data_path("meshes/face.obj"))
    r = simplify_mesh(mesh, target_faces=10000)
    assert abs(r.mesh.n_faces - 10000) <= 200
    assert len(r.vertex_map) == mesh.n_vertices


def test_arguments():
    mesh, _ = sample("plane")
    with pytest.raises(MeshError, match="exactly one"):
        simplify_mesh(mesh)
    with pytest.raises(MeshError, match="exactly one"):
        simplify_mesh(mesh, target_faces=10, ratio=0.5)
    with pytest.raises(MeshError, match="ratio"):
        simplify_mesh(mesh, ratio=1.5)
    same = simplify_mesh(mesh, target_faces=10**6)
    assert same.mesh is mesh and np.array_equal(same.vertex_map, np.arange(mesh.n_vertices))


def test_preserve_border_keeps_the_border():
    from igl_face.mesh.topology import boundary_loops

    mesh, _ = sample("plane")
    border = set(np.concatenate(boundary_loops(mesh.F, mesh.n_vertices)).tolist())
    r = simplify_mesh(mesh, ratio=0.3, preserve_border=True)
    coarse_border = np.concatenate(boundary_loops(r.mesh.F, r.mesh.n_vertices))
    assert len(coarse_border) == len(border)
    assert np.array_equal(np.sort(r.mesh.V[coarse_border], axis=0), np.sort(mesh.V[sorted(border)], axis=0))
