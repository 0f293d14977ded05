"""Mesh repair: each known defect is found and fixed, and vertex_map carries indices across."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

from igl_face import Handles, Mesh, load_mesh
from igl_face.demo import pymeshlab_bunny
from igl_face.errors import HandleError, MeshError
from igl_face.mesh.cleanup import carry_handles, clean_mesh, merge_vertices
from igl_face.mesh.samples import icosphere
from igl_face.mesh.topology import mesh_info


def damaged_sphere():
    """An icosphere (642 vertices, closed, manifold) with one of each defect, and what each one is."""
    V, F = icosphere(3)
    V, F = V.copy(), F.copy()
    n = len(V)
    twin = n  # a copy of vertex 0 used by some of its faces
    fan_tip = n + 1  # a face hanging on an existing edge: that edge gets three faces
    strays = [n + 2, n + 3, n + 4]  # unreferenced
    island = [n + 5, n + 6, n + 7]  # a tiny floating component
    V = np.concatenate([V, V[[0]], [[0, 0, 3.0]], [[5, 5, 5], [6, 5, 5], [5, 6, 5]],
                        [[9, 9, 9], [9.1, 9, 9], [9, 9.1, 9]]])
    around0 = np.flatnonzero((F == 0).any(axis=1))
    F[around0[:2]] = np.where(F[around0[:2]] == 0, twin, F[around0[:2]])
    far = int(np.argmax(V[:n, 2]))  # the top, away from vertex 0
    hole_face = np.flatnonzero((far == F).any(axis=1))[0]
    fan_edge = F[np.flatnonzero((int(np.argmin(V[:n, 2])) == F).any(axis=1))[0], :2]
    F = np.delete(F, hole_face, axis=0)
    F = np.concatenate([F, F[[10]], [[20, 20, 21]], [[fan_edge[1], fan_edge[0], fan_tip]], [island]])
    return V, F, {"twin": twin, "fan_tip": fan_tip, "strays": strays, "island": island}


def step(result, name):
    return next(s for s in result.steps if s.name == name)


def test_known_defects_are_reported_and_fixed():
    V, F, _d = damaged_sphere()
    before = mesh_info(Mesh(V, F))
    assert before["duplicate_faces"] == 1 and before["degenerate_faces"] == 1
    assert before["unreferenced_vertices"] == 3
    assert before["non_manifold_edges"] == 4  # the fan edge, and the three edges of the duplicated face
    assert before["components"] == 2 and before["boundary_loops"] >= 2
    r = clean_mesh(Mesh(V, F), close_holes=10, min_component_faces=5)
    assert step(r, "merge_vertices").detail["merged"] == 1
    s = step(r, "remove_duplicate_faces")
    assert s.faces_before - s.faces_after == 1
    s = step(r, "remove_null_faces")
    assert s.faces_before - s.faces_after == 1
    s = step(r, "repair_non_manifold_edges")
    assert s.faces_before - s.faces_after >= 1
    s = step(r, "remove_small_components")
    assert s.faces_before - s.faces_after == 1
    assert step(r, "close_holes").detail["closed_holes"] >= 1
    a = r.after
    assert a == mesh_info(r.mesh)
    assert a["manifold"] and a["closed"] and a["components"] == 1
    assert a["unreferenced_vertices"] == 0 and a["duplicate_faces"] == 0 and a["degenerate_faces"] == 0
    assert a["euler_characteristic"] == 2 and a["genus"] == 0
    rep = r.report()
    assert rep["steps"][0]["step"] == "merge_vertices" and rep["before"] == before


def test_vertex_map_carries_indices():
    V, F, d = damaged_sphere()
    r = clean_mesh(Mesh(V, F), close_holes=10, min_component_faces=5)
    vm = r.vertex_map
    assert vm.shape == (len(V),) and vm.dtype == np.int64 and not vm.flags.writeable
    kept = vm >= 0
    assert np.array_equal(r.mesh.V[vm[kept]], V[kept])
    assert vm[d["twin"]] == vm[0] >= 0
    assert (vm[d["strays"]] == -1).all() and (vm[d["island"]] == -1).all()
    assert set(vm[kept].tolist()) == set(range(r.mesh.n_vertices))
    removed = set(np.flatnonzero(~kept).tolist())
    assert {*d["strays"], *d["island"]} <= removed <= {*d["strays"], *d["island"], d["fan_tip"]}


def test_carry_handles():
    V, F, d = damaged_sphere()
    r = clean_mesh(Mesh(V, F), close_holes=10, min_component_faces=5)
    h = Handles.from_vertices([0, 5, 100], V[[0, 5, 100]] + 0.1, groups=[0, 1, 1])
    c = carry_handles(h, r.vertex_map)
    assert np.array_equal(c.points(r.mesh.V), h.points(V))
    assert np.array_equal(c.targets, h.targets) and np.array_equal(c.groups, h.groups)
    with pytest.raises(HandleError, match="removed vertices"):
        carry_handles(Handles.at_rest(V, [1, d["strays"][0]]), r.vertex_map)
    both = Handles.at_rest(V, [0, d["twin"]])
    with pytest.raises(HandleError, match="merge='first'"):
        carry_handles(both, r.vertex_map)
    one = carry_handles(both, r.vertex_map, merge="first")
    assert one.k == 1 and one.indices[0] == r.vertex_map[0]


def test_merge_vertices_tolerance():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [1 + 1e-9, 0, 0], [1 + 2e-9, 0, 0], [-0.0, 0, 0]])
    assert np.array_equal(merge_vertices(V), [0, 1, 0, 3, 4, 0])
    assert np.array_equal(merge_vertices(V, 1.5e-9), [0, 1, 0, 1, 1, 0])  # chains merge


def test_clean_mesh_leaves_a_clean_mesh_alone():
    mesh = load_mesh(data_path("meshes/face.obj"))
    r = clean_mesh(mesh)
    assert np.array_equal(r.vertex_map, np.arange(mesh.n_vertices))
    assert np.array_equal(r.mesh.V, mesh.V)
    assert r.mesh.n_faces == mesh.n_faces
    assert all(not s.changed for s in r.steps)
    assert r.before["boundary_loops"] == r.after["boundary_loops"] == 1


def test_clean_bunny_if_available():
    p = pymeshlab_bunny()
    if p is None:
        pytest.skip("pymeshlab's sample bunny is not installed")
    mesh = load_mesh(p)
    r = clean_mesh(mesh, min_component_faces=100)
    kept = r.vertex_map >= 0
    assert np.array_equal(r.mesh.V[r.vertex_map[kept]], mesh.V[kept])
    assert r.after["edge_manifold"] and r.after["unreferenced_vertices"] == 0


def test_bad_parameters():
    V, F = icosphere(1)
    for kw in ({"merge_tolerance": -1}, {"close_holes": 1}, {"min_component_faces": 0}):
        with pytest.raises(MeshError):
            clean_mesh(Mesh(V, F), **kw)
    with pytest.raises(MeshError, match="nothing is left"):
        clean_mesh(Mesh(V, F), min_component_faces=10**6)


def test_input_unchanged():
    V, F, _ = damaged_sphere()
    mesh = Mesh(V, F)
    V0, F0 = mesh.V.copy(), mesh.F.copy()
    clean_mesh(mesh, close_holes=10)
    assert np.array_equal(mesh.V, V0) and np.array_equal(mesh.F, F0)


def test_non_manifold_vertex_is_split_and_origin_tracks_copies():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    F = np.array([[0, 1, 2], [0, 3, 4]])  # a bow tie: vertex 0 joins two fans
    assert mesh_info(Mesh(V, F))["non_manifold_vertices"] == 1
    r = clean_mesh(Mesh(V, F))
    assert step(r, "repair_non_manifold_vertices").vertices_after == 6
    assert r.after["non_manifold_vertices"] == 0 and r.after["manifold"]
    assert np.array_equal(r.vertex_map, np.arange(5))
    assert sorted(r.origin.tolist()) == [0, 0, 1, 2, 3, 4]
    assert np.array_equal(r.mesh.V, V[r.origin])


def test_origin_inverts_vertex_map():
    V, F, _ = damaged_sphere()
    r = clean_mesh(Mesh(V, F), close_holes=10, min_component_faces=5)
    assert np.array_equal(r.mesh.V, V[r.origin])
    assert np.array_equal(r.vertex_map[r.origin], np.arange(r.mesh.n_vertices))


@pytest.mark.parametrize("name", ["bar", "plane", "bumpy", "sphere-with-holes", "knight"])
def test_mesh_info_agrees_with_libigl(name):
    """On manifold meshes, loops, components and edge-manifoldness match libigl's own functions."""
    import igl

    from igl_face.mesh.samples import sample

    if name == "knight":
        mesh = load_mesh(data_path("meshes/decimated-knight.off"))
    elif name == "sphere-with-holes":
        V, F = icosphere(3)
        keep = np.ones(len(F), bool)
        keep[[0, 1, 500, 900, 901, 902]] = False
        F = F[keep]
        mesh = Mesh(V, F)
    else:
        mesh = sample(name)[0]
    info = mesh_info(mesh)
    F = np.asarray(mesh.F)
    assert info["edge_manifold"] == bool(igl.is_edge_manifold(F)[0])
    loops = igl.boundary_loop_all(F)
    assert info["boundary_loops"] == len(loops)
    assert info["boundary_loop_sizes"] == sorted((len(lp) for lp in loops), reverse=True)
    assert info["components"] == int(igl.facet_components(F)[0])
    assert info["vertex_manifold"] == bool(np.asarray(igl.is_vertex_manifold(F)).all())
    assert info["euler_characteristic"] == mesh.n_vertices - info["n_edges"] + mesh.n_faces
