"""The Python API raises the project's errors (never raw TypeErrors or ValueErrors from numpy) for
wrong types, shapes and numbers; failures to write are one clear error."""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np
import pytest
from fitting_helpers import camera, landmarks, synthetic_model

import igl_face
from igl_face.errors import FitError, IglFaceError, LandmarkError, MeshError, PluginError
from igl_face.fitting.camera import Camera
from igl_face.mesh.cleanup import clean_mesh
from igl_face.mesh.samples import sample
from igl_face.mesh.simplify import simplify_mesh


@pytest.fixture(scope="module")
def bar():
    return sample("bar")[0]


def test_camera_project_wrong_shapes():
    c = Camera(1.0, np.eye(3), [0.0, 0.0])
    for bad in ((5, 2), np.zeros((4, 2)), "points", [[1, 2, "x"]]):
        with pytest.raises(FitError, match=r"Camera\.project: points must be a \(k,3\) array"):
            c.project(bad)
    with pytest.raises(FitError, match=r"Camera\.unproject: xy must be a \(k,2\) array"):
        c.unproject(np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(FitError, match=r"depth must be \(2,\) numbers"):
        c.unproject(np.zeros((2, 2)), np.zeros(5))
    np.testing.assert_allclose(c.project([[1.0, 2.0, 3.0]]), [[1.0, -2.0]])


def test_mesh_io_wrong_types(bar, tmp_path):
    with pytest.raises(MeshError, match="load_mesh: expected a file path, got NoneType"):
        igl_face.load_mesh(None)
    with pytest.raises(MeshError, match=r"save_mesh: mesh must be an igl_face\.Mesh \(Mesh\(V, F\) for"):
        igl_face.save_mesh((bar.V, bar.F), tmp_path / "m.obj")
    with pytest.raises(MeshError, match="save_mesh: expected a file path"):
        igl_face.save_mesh(bar, None)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"close_holes": "30"}, r"close_holes \(edges\) must be an integer in \[3, "),
    ({"close_holes": 2}, "close_holes"),
    ({"close_holes": 30.5}, "close_holes"),
    ({"merge_tolerance": float("nan")}, "merge_tolerance must be a number >= 0, got nan"),
    ({"merge_tolerance": -1.0}, "merge_tolerance"),
    ({"min_component_faces": True}, "min_component_faces"),
])
def test_clean_mesh_arguments(bar, kwargs, match):
    with pytest.raises(MeshError, match=match):
        clean_mesh(bar, **kwargs)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"ratio": 0.5, "aggressiveness": float("nan")}, "aggressiveness must be a number in"),
    ({"ratio": float("nan")}, "ratio must be a number in"),
    ({"ratio": 0.0}, "ratio"),
    ({"target_faces": "100"}, "target_faces must be an integer"),
    ({"target_faces": 0}, "target_faces"),
])
def test_simplify_mesh_arguments(bar, kwargs, match):
    with pytest.raises(MeshError, match=match):
        simplify_mesh(bar, **kwargs)


def test_simplify_with_nan_aggressiveness_no_longer_succeeds_silently(bar):
    r = simplify_mesh(bar, ratio=0.5, aggressiveness=7.0)
    assert r.mesh.n_faces < bar.n_faces  # the valid call does the work


def test_fit_checks_image_size_against_the_landmarks():
    model = synthetic_model()
    L = landmarks(model, camera(10, 5, 0, scale=2.0, t=(320.0, 240.0)))
    igl_face.fit(L, (640, 480), model=model, refine=None)
    with pytest.raises(LandmarkError, match=r"fall outside the 64x48 image"):
        igl_face.fit(L, (64, 48), model=model, refine=None)
    with pytest.raises(LandmarkError, match=r"fall outside"):
        igl_face.fit_multi([L, L], [(640, 480), (32, 32)], model=model, refine=None)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"max_iterations": 1_000_000_000}, r"max_iterations must be an integer in \[1, 10000\]"),
    ({"max_iterations": 2.0}, "max_iterations"),
    ({"tolerance": float("nan")}, "tolerance"),
    ({"noise": 0.0}, r"noise must be a number in \(0, 10\]"),
    ({"noise": -1.0}, "noise"),
])
def test_fit_numbers(kwargs, match):
    model = synthetic_model()
    L = landmarks(model, camera(10, 5, 0))
    with pytest.raises(PluginError, match=match):
        igl_face.fit(L, model=model, **kwargs)


def test_disk_full_is_one_clear_error(bar, tmp_path, monkeypatch, capsys):
    """A write that fails half-way (ENOSPC) is 'PATH: cannot write: ...', exit 2, nothing left."""
    real = Path.write_bytes

    def full(self, data):
        real(self, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)
    src = sample("bar")[0]
    with pytest.raises(IglFaceError, match=r"m\.obj: cannot write: No space left on device"):
        igl_face.save_mesh(src, tmp_path / "m.obj")
    assert list(tmp_path.iterdir()) == []
    from igl_face.cli import main

    monkeypatch.undo()
    igl_face.save_mesh(src, tmp_path / "in.obj")
    monkeypatch.setattr(Path, "write_bytes", full)
    assert main(["simplify", str(tmp_path / "in.obj"), str(tmp_path / "out.obj"), "--ratio", "0.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "out.obj: cannot write: No space left on device" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.obj"]


def test_handles_and_mesh_api_wrong_types(bar):
    """These were a TypeError, an IndexError and an AttributeError from inside numpy/os."""
    from igl_face.errors import HandleError

    with pytest.raises(HandleError, match=r"Handles\.load: expected a file path, got list"):
        igl_face.Handles.load(["bar-handles.json"], bar.V, bar.F)
    with pytest.raises(HandleError, match="handle indices must be integers"):
        igl_face.Handles.at_rest(bar.V, np.array([1.5]))
    with pytest.raises(MeshError, match=r"mesh_info: mesh must be an igl_face\.Mesh, got NoneType"):
        igl_face.mesh_info(None)


def test_compare_methods_argument(bar):
    from igl_face.deform.compare import _specs

    assert [s.name for s in _specs("biharmonic", {})] == ["biharmonic"]  # was 'b', 'i', ...: unknown
    with pytest.raises(PluginError, match="methods is empty"):
        _specs([], {})


def test_fit_batch_non_numeric_input_is_a_landmark_error():
    model = synthetic_model()
    with pytest.raises(LandmarkError, match=r"fit_batch: landmarks must be a \(B,68,2\) array"):
        igl_face.fit_batch("faces/", model=model)  # was: could not convert string to float
    with pytest.raises(LandmarkError, match=r"fit_batch: image_sizes must be \(1,2\)"):
        igl_face.fit_batch(np.zeros((1, 68, 2)), [["w", "h"]], model=model)


def test_a_corrupted_npz_model_closes_its_file(tmp_path):
    import warnings

    p = tmp_path / "m.npz"
    p.write_bytes(b"PK\x03\x04" + b"x" * 500)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResourceWarning)
        with pytest.raises(IglFaceError, match=r"not a readable \.npz model file"):
            igl_face.load_model(p)
        import gc

        gc.collect()  # an unclosed file warns when collected
