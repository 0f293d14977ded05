"""Conformance checks for plugins, in the spirit of scikit-learn's ``check_estimator``.

``check_plugin(kind, name)`` runs every check of that kind on the registered plugin and raises
``AssertionError`` naming the check that failed. ``checks_for(kind)`` lists them, so that a test
suite can parametrise over ``(plugin, check)`` pairs, third-party plugins included::

    @pytest.mark.parametrize("kind,name,check", igl_face.testing.all_cases())
    def test_conformance(kind, name, check):
        check(kind, name)

``assert_matches_reference(mesh, handles, reference, methods=...)`` is the regression check across
deformation methods (``igl_face.testing.reference``), with its pytest plugin
(``--igl-face-update-references``, fixture ``igl_face_reference``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from igl_face.plugin import Plugin
from igl_face.registry import KINDS, registry
from igl_face.testing.reference import assert_matches_reference, updating_references

__all__ = ["all_cases", "assert_matches_reference", "check", "check_plugin", "checks_for",
           "updating_references"]

Check = Callable[[str, str], None]
_CHECKS: dict[str | None, list[Check]] = {}


def check(kind: str | None = None) -> Callable[[Check], Check]:
    """Register a conformance check for plugins of ``kind`` (``None``: every kind)."""

    def deco(fn: Check) -> Check:
        _CHECKS.setdefault(kind, []).append(fn)
        return fn

    return deco


def checks_for(kind: str) -> list[Check]:
    """Every check that applies to plugins of ``kind``."""
    _load_kind_checks()
    return [*_CHECKS.get(None, []), *_CHECKS.get(kind, [])]


def all_cases() -> list[tuple[str, str, Check]]:
    """``(kind, name, check)`` for every registered plugin and every check of its kind."""
    return [(k, n, c) for k in KINDS for n in registry.names(k) for c in checks_for(k)]


def check_plugin(kind: str, name: str) -> None:
    """Run every check of ``kind`` on plugin ``name``; raise ``AssertionError`` on the first failure."""
    for c in checks_for(kind):
        try:
            c(kind, name)
        except AssertionError as exc:
            raise AssertionError(f"{kind} plugin '{name}' fails {c.__name__}: {exc}") from exc


def _load_kind_checks() -> None:
    # Kind-specific checks live beside their interface, in igl_face.testing.<kind> modules.
    import importlib

    for mod in ("igl_face.testing.deformer", "igl_face.testing.fitting", "igl_face.testing.detector",
                "igl_face.testing.model_loader"):
        importlib.import_module(mod)


# ---- checks for every plugin --------------------------------------------------------------
@check()
def check_class_contract(kind: str, name: str) -> None:
    """The class is a Plugin of its kind, with a summary and keyword-only parameters."""
    cls = registry.get(kind, name)
    assert issubclass(cls, Plugin), "not a Plugin subclass"
    assert cls.kind == kind, f"declares kind {cls.kind!r}"
    assert cls.name == name, f"declares name {cls.name!r}, registered as {name!r}"
    assert cls.summary(), "has no docstring summary"
    assert name == name.lower() and " " not in name and "_" not in name, "name must be lower-case-dashed"
    if cls.__init__ is object.__init__:
        return  # no constructor: no parameters
    sig = inspect.signature(cls.__init__)
    for p in list(sig.parameters.values())[1:]:
        assert p.kind == p.KEYWORD_ONLY, f"parameter {p.name!r} must be keyword-only"
        assert p.default is not p.empty, f"parameter {p.name!r} needs a default"


@check()
def check_params_declared(kind: str, name: str) -> None:
    """Every parameter is declared in the schema (with a doc), and its default fits the schema."""
    cls = registry.get(kind, name)
    names = cls.param_names()
    missing = [n for n in names if n not in cls.schema]
    assert not missing, f"parameters {missing} are not declared in {cls.__name__}.schema"
    extra = [n for n in cls.schema if n not in names]
    assert not extra, f"schema declares {extra}, which the constructor does not take"
    for n, default in cls.param_defaults().items():
        spec = cls.schema[n]
        assert spec.doc, f"parameter {n!r} has no doc in the schema"
        spec.check(default, n, cls.label())


@check()
def check_constructor_stores_params(kind: str, name: str) -> None:
    """The constructor stores each parameter unchanged, and get_params returns them."""
    cls = registry.get(kind, name)
    obj = cls()
    params = obj.get_params()
    assert set(params) == set(cls.param_names()), "get_params does not list every parameter"
    for k, v in cls.param_defaults().items():
        assert params[k] is v or params[k] == v, f"parameter {k!r} changed by the constructor"
    again = cls(**params)
    assert again.get_params().keys() == params.keys()


@check()
def check_describable(kind: str, name: str) -> None:
    """describe() gives a JSON-ready summary and parameters."""
    import json

    d = registry.describe(kind, name)
    json.dumps(d)
    assert d["summary"] and isinstance(d["params"], dict)
