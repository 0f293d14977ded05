"""The plugin base class: parameters stored by the constructor, described by ``get_params``.

As in scikit-learn, a plugin's constructor takes keyword-only parameters and stores each one
unchanged under its own name; all work happens in the methods of its kind. That makes every
plugin describable (``get_params``, ``describe``) and re-creatable from its parameters.
"""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

from igl_face.errors import PluginError


class Plugin:
    """Base class of every igl-face plugin.

    Subclasses set ``name`` (short, lower-case, dashes) and ``kind``, write a docstring whose
    first line is the summary, and may declare ``capabilities`` (for example ``soft_handles``,
    ``surface_handles``, ``rigid_invariant``, ``needs_model``) instead of being checked by name.
    """

    name: ClassVar[str] = ""
    kind: ClassVar[str] = ""
    capabilities: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def param_names(cls) -> list[str]:
        """The constructor's keyword parameters, in order."""
        sig = inspect.signature(cls.__init__)
        return [
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]

    @classmethod
    def param_defaults(cls) -> dict[str, Any]:
        """Each parameter's default value (``inspect.Parameter.empty`` where it has none)."""
        sig = inspect.signature(cls.__init__)
        return {n: sig.parameters[n].default for n in cls.param_names()}

    @classmethod
    def summary(cls) -> str:
        """The first line of the class docstring."""
        doc = inspect.getdoc(cls) or ""
        return doc.strip().splitlines()[0] if doc.strip() else ""

    def get_params(self) -> dict[str, Any]:
        """The parameters this instance was built with, by name."""
        return {n: getattr(self, n) for n in self.param_names()}

    def set_params(self, **params: Any) -> Plugin:
        """Return a new instance with some parameters changed."""
        unknown = sorted(set(params) - set(self.param_names()))
        if unknown:
            raise PluginError(
                f"{self.kind} plugin '{self.name}' has no parameter(s) {unknown}; "
                f"its parameters are {self.param_names()}"
            )
        return type(self)(**{**self.get_params(), **params})

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"
