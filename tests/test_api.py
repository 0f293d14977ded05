"""The public API without surprises: module names, discoverable names, short reprs, renamed fields."""

from __future__ import annotations

import numpy as np
import pytest


def test_the_registry_module_is_the_registry():
    import igl_face
    import igl_face.registry

    assert igl_face.registry is __import__("sys").modules["igl_face.registry"]
    assert "deformer" in igl_face.registry.KINDS
    assert "arap" in igl_face.registry.names("deformer")
    assert igl_face.registry.create("deformer", "arap").name == "arap"


def test_dir_lists_the_lazy_names_and_the_plugin_bases():
    import igl_face

    names = dir(igl_face)
    for n in ("fit", "fit_multi", "compare", "load_model", "Deformer", "PreparedDeformation", "CameraStage",
              "RefineStage", "ModelLoader", "Plugin", "Param", "save_landmarks"):
        assert n in names, n
        assert getattr(igl_face, n) is not None


def test_reprs_are_short():
    from igl_face.deform import Handles
    from igl_face.fitting.api import fit
    from igl_face.testing.fitting import check_model

    model = check_model()
    assert len(repr(model)) < 200 and "MorphableModel(" in repr(model)
    lm = np.full((68, 2), np.nan)
    idx = np.flatnonzero(model.landmark_vertices >= 0)
    rng = np.random.default_rng(2)
    P = model.shape(rng.normal(size=model.n_identity) * 0.3)
    lm[idx] = P[model.landmark_vertices[idx], :2] * [3.0, -3.0] + [200.0, 200.0]
    result = fit(lm, (400, 400), model=model, contour="none")
    assert len(repr(result)) < 300 and "rms_residual_px" in repr(result)
    h = Handles.at_rest(np.eye(3), [0, 1, 2])
    assert len(repr(h)) < 120


def test_handle_indices_are_named_as_indices():
    from igl_face.deform import Handles

    h = Handles.at_rest(np.eye(3), [0, 2])
    assert h.vertex_ids.shape == (2, 3)
    with pytest.warns(DeprecationWarning, match="vertex_ids"):
        assert np.array_equal(h.vertices, h.vertex_ids)
