"""The declared parameter schema: validation at creation, one --param syntax, describe and help."""

from __future__ import annotations

import math
from typing import ClassVar

import pytest

from igl_face import Param, PluginError, registry
from igl_face.cli import main
from igl_face.cli.params import grouped_params, plugin_params, schema_help, split_param
from igl_face.deform import Deformer


def _all_plugins():
    return [(k, n) for k in registry.kinds() for n in registry.names(k)]


@pytest.mark.parametrize("kind,name", _all_plugins())
def test_every_builtin_parameter_is_declared(kind, name):
    cls = registry.get(kind, name)
    assert set(cls.schema) == set(cls.param_names()), f"{kind} {name}: schema and constructor differ"
    for key, spec in cls.schema.items():
        assert spec.doc, f"{kind} {name}: {key} has no doc"


@pytest.mark.parametrize("kind,name,params", [
    ("deformer", "arap", {"energy": "bogus"}),
    ("deformer", "arap", {"iterations": 0}),
    ("deformer", "arap", {"iterations": 10**9}),
    ("deformer", "arap", {"iterations": 2.5}),
    ("deformer", "arap", {"tolerance": math.nan}),
    ("deformer", "arap", {"tolerance": -1.0}),
    ("deformer", "biharmonic", {"k": 4}),
    ("deformer", "face-ik", {"relative": "yes"}),
    ("deformer", "laplacian", {"rotate": 1}),
    ("refine", "gauss-newton", {"max_steps": 2.5}),
    ("refine", "gauss-newton", {"noise": -1.0}),
    ("expression", "blendshapes", {"noise_px": math.inf}),
    ("identity", "linear-prior", {"noise": 0.0}),
    ("contour", "convex-hull", {"hysteresis": math.nan}),
    ("contour", "model-contour", {"sides": "left"}),
])
def test_bad_values_are_refused_at_creation(kind, name, params):
    with pytest.raises(PluginError, match=f"{kind} plugin '{name}': parameter {next(iter(params))}="):
        registry.create(kind, name, **params)


def test_direct_construction_validates_too():
    cls = registry.get("deformer", "arap")
    with pytest.raises(PluginError, match="energy"):
        cls(energy="bogus")
    assert cls(iterations=3).iterations == 3


def test_parse_by_schema():
    cls = registry.get("deformer", "face-ik")
    for text, value in [("false", False), ("False", False), ("0", False), ("true", True), ("Yes", True)]:
        assert cls.parse_param("relative", text) is value
    arap = registry.get("deformer", "arap")
    assert arap.parse_param("iterations", "50") == 50
    assert arap.parse_param("tolerance", "none") is None
    assert arap.parse_param("tolerance", "1e-4") == 1e-4
    assert arap.parse_param("energy", "elements") == "elements"
    for name, text in [("iterations", "2.5"), ("iterations", "many"), ("tolerance", "nan"), ("energy", "x")]:
        with pytest.raises(PluginError, match=f"parameter {name}="):
            arap.parse_param(name, text)
    with pytest.raises(PluginError, match="has no parameter 'bogus'"):
        arap.parse_param("bogus", "1")


def test_param_syntax():
    assert split_param("a=1") == (None, "a", "1")
    assert split_param("arap.iterations = 5", qualified=True) == ("arap", "iterations", " 5")
    assert grouped_params(["arap.iterations=5", "laplacian.rotate=false"]) == {
        "arap": {"iterations": "5"}, "laplacian": {"rotate": "false"}}
    for bad in ["a", "=1", ""]:
        with pytest.raises(PluginError, match="expected NAME=VALUE"):
            split_param(bad)
    with pytest.raises(PluginError, match=r"expected OWNER\.NAME=VALUE"):
        split_param("iterations=5", qualified=True)
    parsed = plugin_params("deformer", "face-ik", ["identity=false", "sigma=2"])
    assert parsed == {"identity": False, "sigma": 2.0}


def test_same_value_syntax_in_deform_and_edit_help(capsys):
    text = schema_help("deformer", "arap")
    assert "iterations=500" in text and "[int in [1, 100000]]" in text


def test_describe_carries_the_schema():
    d = registry.describe("deformer", "arap")
    assert d["schema"]["energy"]["choices"] == ["spokes", "spokes-and-rims", "elements"]
    assert d["schema"]["tolerance"]["optional"] is True


class _NoParams(Deformer):
    """A deformer without parameters and without a constructor."""

    name: ClassVar[str] = "no-params"

    def prepare(self, mesh, handles):  # pragma: no cover - not run
        raise NotImplementedError


class _Declared(Deformer):
    """A deformer with one declared parameter."""

    name: ClassVar[str] = "declared"
    schema: ClassVar[dict[str, Param]] = {"strength": Param(float, "how strong", low=0.0, high=1.0)}

    def __init__(self, *, strength: float = 0.5) -> None:
        self.strength = strength

    def prepare(self, mesh, handles):  # pragma: no cover - not run
        raise NotImplementedError


def test_plugin_without_constructor_passes_the_contract():
    from igl_face.testing import check_class_contract, check_constructor_stores_params

    registry.register(_NoParams, "deformer", "no-params")
    try:
        check_class_contract("deformer", "no-params")
        check_constructor_stores_params("deformer", "no-params")
        assert registry.describe("deformer", "no-params")["params"] == {}
    finally:
        registry.unregister("deformer", "no-params")


def test_third_party_schema_and_set_params():
    obj = _Declared(strength=0.2)
    again = obj.set_params(strength=0.9)
    assert again is not obj and obj.strength == 0.2 and again.strength == 0.9
    with pytest.raises(PluginError, match="strength=2"):
        obj.set_params(strength=2)


def test_cli_refuses_bad_param_before_work(tmp_path, capsys):
    out = tmp_path / "out.obj"
    code = main(["deform", "bar", "--method", "arap", "--param", "iterations=0", "--out", str(out)])
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "iterations=0" in err


def test_fit_help_shows_the_default_stages_and_their_parameters(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    out = capsys.readouterr().out
    assert "--refine gauss-newton" in out and "max_steps=8" in out and "--param KIND.NAME=VALUE" in out


def test_plugins_table_lists_parameters(capsys):
    assert main(["plugins", "--kind", "deformer"]) == 0
    out = capsys.readouterr().out
    assert "iterations=500" in out and "relative=true" in out
    assert main(["plugins", "--kind", "deformer", "--brief"]) == 0
    assert "iterations=500" not in capsys.readouterr().out


def test_default_stages_are_defined_once():
    import inspect

    from igl_face.fitting.api import fit, fit_multi
    from igl_face.fitting.driver import DEFAULT_STAGES, make_fitter

    for fn in (fit, fit_multi, make_fitter):
        sig = inspect.signature(fn)
        for kind, name in DEFAULT_STAGES.items():
            assert sig.parameters[kind].default == name, (fn.__name__, kind)
