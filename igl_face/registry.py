"""The plugin registry: every deformer, fitter stage, model loader and landmark detector, found by
kind and name.

``igl_face.registry`` is this module; its functions (``names``, ``get``, ``create``, ``describe``,
``register`` ...) are the methods of the process-wide ``Registry``, so ``igl_face.registry.KINDS``
and ``igl_face.registry.create("deformer", "arap")`` both work.

Plugins are discovered through ``importlib.metadata`` entry points, one group per kind
(``igl_face.deformer``, ``igl_face.camera``, ...). The built-in plugins register through the
same groups as any third-party package; this module never imports a plugin by name. A plugin
that fails to import is recorded with its error and does not take the others down.
"""

from __future__ import annotations

import difflib
import inspect
import traceback
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from igl_face.errors import PluginError
from igl_face.jsonable import jsonable
from igl_face.plugin import Plugin

KINDS: dict[str, str] = {
    "deformer": "mesh deformation methods: prepare for a mesh and handles, then solve per drag",
    "camera": "fitter stage: estimate the camera from 3D model points and 2D landmarks",
    "contour": "fitter stage: choose model vertices for the face-outline landmarks",
    "expression": "fitter stage: solve the expression coefficients",
    "identity": "fitter stage: solve the identity coefficients (shared across views)",
    "refine": "fitter stage: jointly refine camera and coefficients",
    "model": "morphable model loaders",
    "detector": "landmark detectors: faces and their landmarks in a photo",
}


def entry_point_group(kind: str) -> str:
    """The entry-point group that plugins of ``kind`` register under."""
    return f"igl_face.{kind}"


@dataclass(frozen=True)
class LoadFailure:
    """A plugin that is registered but could not be loaded."""

    kind: str
    name: str
    target: str
    error: str
    traceback: str


class Registry:
    """Plugins by kind and name, loaded lazily from entry points."""

    def __init__(self) -> None:
        self._plugins: dict[str, dict[str, type[Plugin]]] | None = None
        self._failures: list[LoadFailure] = []
        self._extra: dict[str, dict[str, type[Plugin]]] = {}

    def _load(self, kinds: Iterable[str] = tuple(KINDS)) -> dict[str, dict[str, type[Plugin]]]:
        """The plugins of ``kinds``, each kind loaded on first use: a process that only fits faces
        (a batch worker) never imports the deformers and their compiled kernels."""
        if self._plugins is None:
            self._plugins, self._failures = {}, []
        for kind in kinds:
            if kind in self._plugins:
                continue
            plugins: dict[str, type[Plugin]] = {}
            for ep in metadata.entry_points(group=entry_point_group(kind)):
                if ep.name in plugins:
                    continue
                try:
                    cls = ep.load()
                    _check_plugin_class(cls, kind, ep.name)
                except Exception as exc:  # a broken plugin must not take the others down
                    self._failures.append(
                        LoadFailure(kind, ep.name, ep.value, f"{type(exc).__name__}: {exc}",
                                    traceback.format_exc())
                    )
                    continue
                plugins[ep.name] = cls
            self._plugins[kind] = plugins
        return self._plugins

    def reload(self) -> None:
        """Forget what was discovered, so that newly installed plugins are found."""
        self._plugins = None
        self._failures = []

    def register(self, cls: type[Plugin], kind: str | None = None, name: str | None = None) -> None:
        """Register a plugin class at run time (for scripts and tests; packages use entry points)."""
        kind = kind or cls.kind
        name = name or cls.name
        _check_kind(kind)
        _check_plugin_class(cls, kind, name)
        self._extra.setdefault(kind, {})[name] = cls

    def unregister(self, kind: str, name: str) -> None:
        """Remove a plugin registered with ``register``."""
        self._extra.get(kind, {}).pop(name, None)

    def kinds(self) -> list[str]:
        """Every plugin kind."""
        return list(KINDS)

    def names(self, kind: str) -> list[str]:
        """The names of the loaded plugins of ``kind``, sorted."""
        _check_kind(kind)
        return sorted({*self._load((kind,))[kind], *self._extra.get(kind, {})})

    def failures(self) -> list[LoadFailure]:
        """Plugins that are registered but failed to load, with their errors."""
        self._load()
        return list(self._failures)

    def get(self, kind: str, name: str) -> type[Plugin]:
        """The plugin class ``name`` of ``kind``; an unknown name lists the available ones."""
        _check_kind(kind)
        found = {**self._load((kind,))[kind], **self._extra.get(kind, {})}
        if name in found:
            return found[name]
        for f in self._failures:
            if f.kind == kind and f.name == name:
                raise PluginError(f"{kind} plugin '{name}' failed to load: {f.error}")
        available = sorted(found)
        close = difflib.get_close_matches(name, available, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise PluginError(
            f"no {kind} plugin named '{name}'{hint} Available: {', '.join(available) or 'none'}"
        )

    def create(self, kind: str, name: str, **params: Any) -> Plugin:
        """An instance of plugin ``name`` of ``kind`` built with ``params``, each checked against the
        plugin's schema here (``PluginError``), not later where it is used."""
        cls = self.get(kind, name)
        unknown = sorted(set(params) - set(cls.param_names()))
        if unknown:
            raise PluginError(
                f"{kind} plugin '{name}' has no parameter(s) {', '.join(unknown)}; "
                f"its parameters are: {', '.join(cls.param_names()) or 'none'}"
            )
        try:
            return cls(**params)
        except (TypeError, ValueError) as exc:
            raise PluginError(f"{kind} plugin '{name}': bad parameters: {exc}") from exc

    def describe(self, kind: str, name: str) -> dict[str, Any]:
        """``{"name", "kind", "summary", "params": {name: default}, "schema": {name: Param.as_dict()},
        "capabilities"}``."""
        cls = self.get(kind, name)
        params = {
            k: (None if v is inspect.Parameter.empty else jsonable(v))
            for k, v in cls.param_defaults().items()
        }
        schema = {k: cls.schema[k].as_dict() for k in cls.param_names() if k in cls.schema}
        return {
            "name": name,
            "kind": kind,
            "summary": cls.summary(),
            "params": params,
            "schema": schema,
            "capabilities": sorted(cls.capabilities),
        }


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        close = difflib.get_close_matches(kind, list(KINDS), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise PluginError(f"no plugin kind '{kind}'{hint} Kinds: {', '.join(KINDS)}")


def _check_plugin_class(cls: object, kind: str, name: str) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Plugin)):
        raise PluginError(f"entry point '{name}' of kind '{kind}' is not an igl_face Plugin class")
    if cls.kind != kind:
        raise PluginError(f"plugin '{name}' declares kind '{cls.kind}', registered as '{kind}'")
    from igl_face.capabilities import check_capabilities

    check_capabilities(cls, kind, name)


registry = Registry()
"""The process-wide registry; this module's functions below are its methods."""

kinds = registry.kinds
names = registry.names
get = registry.get
create = registry.create
describe = registry.describe
failures = registry.failures
register = registry.register
unregister = registry.unregister
reload = registry.reload
