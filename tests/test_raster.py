"""The rasteriser: analytic coverage, depth test, barycentric reconstruction, surface-point lookup."""

from __future__ import annotations

import numpy as np
import pytest

from igl_face.errors import IglFaceError, MeshError
from igl_face.image.raster import interpolate, lookup, rasterize, visible_faces


def _centres(w, h):
    c, r = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    return c, r


def test_triangle_coverage_is_analytic():
    V = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0], [0.0, 10.0, 1.0]])
    ras = rasterize(V, np.array([[0, 1, 2]]), (12, 12))
    cx, cy = _centres(12, 12)
    expected = cx + cy <= 10.0
    assert expected.sum() == 55
    np.testing.assert_array_equal(ras.mask, expected)
    assert ras.face_id.dtype == np.int64 and ras.bary.shape == (12, 12, 3)
    assert np.all(ras.depth[expected] == 1.0) and np.all(np.isneginf(ras.depth[~expected]))


def test_quad_covers_rectangle_once_without_gaps():
    V = np.array([[2.0, 3.0, 0.0], [8.0, 3.0, 0.0], [8.0, 7.0, 0.0], [2.0, 7.0, 0.0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    ras = rasterize(V, F, (10, 10))
    expected = np.zeros((10, 10), bool)
    expected[3:7, 2:8] = True
    np.testing.assert_array_equal(ras.mask, expected)
    assert set(np.unique(ras.face_id[expected])) == {0, 1}


def test_barycentrics_reconstruct_pixel_centres_and_depth():
    rng = np.random.default_rng(0)
    V = np.column_stack([rng.uniform(0, 40, (30, 2)), rng.uniform(-5, 5, 30)])
    F = np.array([rng.choice(30, 3, replace=False) for _ in range(40)])
    ras = rasterize(V, F, (40, 40))
    m = ras.mask
    assert m.sum() > 100
    tri = F[ras.face_id[m]]
    rec = np.einsum("kj,kjd->kd", ras.bary[m], V[tri])
    cx, cy = _centres(40, 40)
    np.testing.assert_allclose(rec[:, 0], cx[m], atol=1e-9)
    np.testing.assert_allclose(rec[:, 1], cy[m], atol=1e-9)
    np.testing.assert_allclose(rec[:, 2], ras.depth[m], atol=1e-9)
    assert np.all(ras.bary[m] >= 0) and np.allclose(ras.bary[m].sum(axis=1), 1.0)
    np.testing.assert_allclose(interpolate(ras, V[:, :2])[m], rec[:, :2], atol=1e-12)
    assert np.isnan(interpolate(ras, V[:, :2])[~m]).all()


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_depth_test_keeps_the_nearest(order):
    near = [[0.0, 0.0, 5.0], [20.0, 0.0, 5.0], [0.0, 20.0, 5.0]]
    far = [[2.0, 2.0, -1.0], [18.0, 2.0, -1.0], [2.0, 18.0, -1.0]]
    tris = [near, far]
    V = np.array(tris[order[0]] + tris[order[1]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    ras = rasterize(V, F, (20, 20))
    near_id = order.index(0)
    assert np.all(ras.face_id[ras.mask] == near_id)
    vis = visible_faces(ras)
    assert vis[near_id] and not vis[1 - near_id]


def test_depth_test_with_crossing_triangles():
    # a tilted triangle crosses a flat one: each wins where it is nearer
    V = np.array([[0, 0, 0], [20, 0, 0], [0, 20, 0], [0, 0, -10], [20, 0, 10], [0, 20, -10.0]])
    ras = rasterize(V, np.array([[0, 1, 2], [3, 4, 5]]), (20, 20))
    cx, _ = _centres(20, 20)
    m = ras.mask
    np.testing.assert_array_equal(ras.face_id[m], np.where(cx[m] > 10, 1, 0))


def test_equal_depth_ties_go_to_the_lower_index_and_culling():
    V = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0], [0.0, 10.0, 1.0]])
    ras = rasterize(V, np.array([[0, 2, 1], [0, 1, 2]]), (10, 10))
    assert np.all(ras.face_id[ras.mask] == 0)
    # [0, 1, 2] has positive signed area in y-down image coordinates: clockwise on screen
    culled = rasterize(V, np.array([[0, 2, 1], [0, 1, 2]]), (10, 10), cull_backfaces=True)
    assert np.all(culled.face_id[culled.mask] == 0)
    assert not rasterize(V, np.array([[0, 1, 2]]), (10, 10), cull_backfaces=True).mask.any()


def test_lookup_gives_exact_surface_points():
    V = np.array([[0.0, 0.0, 5.0], [20.0, 0.0, 5.0], [0.0, 20.0, 5.0],
                  [0.0, 0.0, 0.0], [20.0, 0.0, 0.0], [20.0, 20.0, 0.0]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    ras = rasterize(V, F, (20, 20))
    xy = np.array([[3.3, 4.7], [15.2, 10.1], [1.0, 18.5], [30.0, 30.0]])
    fids, bary = lookup(ras, xy)
    np.testing.assert_array_equal(fids, [0, 1, 0, -1])
    rec = np.einsum("kj,kjd->kd", bary[:3], V[F[fids[:3]], :2])
    np.testing.assert_allclose(rec, xy[:3], atol=1e-12)
    assert np.all(bary[3] == 0)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(MeshError, match=r"\(n,3\)"):
        rasterize(np.zeros((3, 2)), np.array([[0, 1, 2]]), (4, 4))
    with pytest.raises(MeshError, match="indices"):
        rasterize(np.zeros((3, 3)), np.array([[0, 1, 3]]), (4, 4))
    with pytest.raises(IglFaceError, match="size"):
        rasterize(np.zeros((3, 3)), np.array([[0, 1, 2]]), (0, 4))


def test_inputs_not_modified_and_outputs_read_only():
    V = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0], [0.0, 10.0, 1.0]])
    F = np.array([[0, 1, 2]])
    V0, F0 = V.copy(), F.copy()
    ras = rasterize(V, F, (10, 10))
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)
    assert not ras.face_id.flags.writeable
