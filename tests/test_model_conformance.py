"""The model-loader conformance checks catch broken loaders (each check fails on its defect)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from igl_face.errors import ModelError
from igl_face.fitting.model import ModelLoader
from igl_face.plugin import Param
from igl_face.registry import registry
from igl_face.testing import check_plugin, checks_for
from igl_face.testing import model as model_checks


def _good():
    return model_checks.synthetic_model()


def _loader(name, make, with_path=True):
    """A loader plugin class whose load() returns make(path)."""
    if with_path:
        def __init__(self, *, path: str | None = None) -> None:
            self.path = path

        def load(self):
            if self.path is not None and not self.path.endswith("synthetic.npz"):
                raise ModelError(f"{self.path}: cannot read this model")
            return make(self.path)
    else:
        def __init__(self) -> None:
            pass

        def load(self):
            return make(None)
    doc = f"A test loader ({name})."
    schema = {"path": Param(str, "the model file", optional=True)} if with_path else {}
    return type(name.title().replace("-", ""), (ModelLoader,),
                {"name": name, "__doc__": doc, "__init__": __init__, "load": load, "schema": schema})


@pytest.fixture
def registered():
    names = []

    def add(cls):
        registry.register(cls)
        names.append(cls.name)
        model_checks._load.cache_clear()
        return cls.name

    yield add
    for n in names:
        registry.unregister("model", n)
    model_checks._load.cache_clear()


def test_a_good_loader_passes(registered):
    check_plugin("model", registered(_loader("good-model", lambda p: _good())))


def _swap_sides(m):
    return dataclasses.replace(m, contour_right=m.contour_left, contour_left=m.contour_right)


def _unused_vertex(m):
    V = np.vstack([m.mean, [[0.0, 0.0, 0.0]]])
    z = np.zeros((3, m.n_identity))
    ze = np.zeros((3, m.n_expression))
    return dataclasses.replace(m, mean=V, identity_basis=np.vstack([m.identity_basis, z]),
                               expression_basis=np.vstack([m.expression_basis, ze]))


def _shared_landmark(m):
    lm = m.landmark_vertices.copy()
    lm[30] = lm[31]
    return dataclasses.replace(m, landmark_vertices=lm)


def _huge_basis(m):
    B = np.array(m.identity_basis)
    B[0, 0] = 1e6  # one float overwritten: a 1e6 mm mesh
    return dataclasses.replace(m, identity_basis=B)


_rng = np.random.default_rng()


def _random_mean(m):
    return dataclasses.replace(m, mean=m.mean + _rng.normal(0, 1e-3, m.mean.shape))


@pytest.mark.parametrize(("defect", "make", "check", "message"), [
    ("sides", lambda p: _swap_sides(_good()), "check_contour_candidates", "right eye's side"),
    ("unused", lambda p: _unused_vertex(_good()), "check_arrays_and_shapes", "belong to no face"),
    ("shared", lambda p: _shared_landmark(_good()), "check_landmark_map", "same vertex"),
    ("huge", lambda p: _huge_basis(_good()), "check_arrays_and_shapes", "ten times the face"),
    ("random", lambda p: _random_mean(_good()), "check_deterministic_load", "differs between two loads"),
])
def test_each_defect_is_caught(registered, defect, make, check, message):
    name = registered(_loader(f"broken-{defect}", make))
    with pytest.raises(AssertionError, match=rf"fails {check}: .*{message}"):
        check_plugin("model", name)


def test_a_loader_raising_another_exception_fails(registered):
    def boom(p):
        raise KeyError("mean")

    name = registered(_loader("broken-raises", boom))
    with pytest.raises(AssertionError, match=r"check_load_returns_a_model_or_model_error: .*KeyError"):
        check_plugin("model", name)


def test_a_loader_that_ignores_a_bad_path_fails(registered):
    def lenient_init(self, *, path: str | None = None) -> None:
        self.path = path

    cls = type("Lenient", (ModelLoader,), {"name": "broken-lenient", "__doc__": "Loads whatever.",
                                           "__init__": lenient_init, "load": lambda self: _good(),
                                           "schema": {"path": Param(str, "the model file", optional=True)}})
    name = registered(cls)
    with pytest.raises(AssertionError, match=r"check_clear_errors: path=missing loaded without an error"):
        check_plugin("model", name)


def test_a_loader_that_cannot_load_here_is_skipped_not_passed(registered):
    import unittest

    def missing(p):
        raise ModelError("the model files are not installed")

    name = registered(_loader("not-installed", missing, with_path=False))
    check = next(c for c in checks_for("model") if c.__name__ == "check_arrays_and_shapes")
    with pytest.raises(unittest.SkipTest, match="not installed"):
        check("model", name)
