"""The plugin base class and its declared parameter schema.

As in scikit-learn, a plugin's constructor takes keyword-only parameters and stores each one
unchanged under its own name; all work happens in the methods of its kind. Each parameter is
also declared in the class's ``schema`` (a ``Param``: type, range or choices, a one-line doc),
from which come validation when the plugin is created, the ``plugins`` listing and ``describe``,
the one ``--param NAME=VALUE`` syntax of every command, and the ``--help`` texts::

    class Smooth(Deformer):
        \"\"\"Smooth the free vertices.\"\"\"
        name = "smooth"
        schema = {"iterations": Param(int, "smoothing rounds", low=0, high=1000)}

        def __init__(self, *, iterations: int = 10) -> None:
            self.iterations = iterations

A parameter the schema does not declare (a third-party plugin written before schemas) is still
accepted and parsed from the command line as a JSON value, else as a string.
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from igl_face.errors import PluginError

_TYPES = (bool, int, float, str)
_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}
_NONE = {"none", "null"}


@dataclass(frozen=True)
class Param:
    """The schema of one plugin parameter.

    type : ``bool``, ``int``, ``float`` or ``str``
    doc : one line saying what the parameter does
    choices : the allowed strings (for ``str``)
    low, high : the allowed range (numbers; inclusive unless ``low_open`` / ``high_open``)
    optional : ``None`` is allowed too (it means "automatic" or "not set": say which in ``doc``)
    """

    type: type
    doc: str
    choices: tuple[str, ...] | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    optional: bool = False

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise PluginError(f"Param type must be one of bool, int, float, str, not {self.type!r}")
        if self.choices is not None and self.type is not str:
            raise PluginError("Param choices are for str parameters")

    def check(self, value: Any, name: str, owner: str) -> None:
        """Raise ``PluginError`` naming ``owner`` and ``name`` unless ``value`` fits the schema."""
        bad = self._problem(value)
        if bad:
            raise PluginError(f"{owner}: parameter {name}={value!r}: {bad}")

    def _problem(self, value: Any) -> str | None:
        if value is None:
            return None if self.optional else f"expected {self.describe()}"
        t = self.type
        if t is bool:
            ok = isinstance(value, (bool, _np_bool()))
        elif t is int:
            ok = isinstance(value, numbers.Integral) and not isinstance(value, (bool, _np_bool()))
        elif t is float:
            ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, _np_bool()))
        else:
            ok = isinstance(value, str)
        if not ok:
            return f"expected {self.describe()}"
        if t in (int, float):
            x = float(value)
            if not math.isfinite(x):
                return f"must be a finite number ({self.describe()})"
            if self.low is not None and (x < self.low or (self.low_open and x == self.low)):
                return f"out of range ({self.describe()})"
            if self.high is not None and (x > self.high or (self.high_open and x == self.high)):
                return f"out of range ({self.describe()})"
        if self.choices is not None and value not in self.choices:
            return f"expected one of {', '.join(self.choices)}"
        return None

    def parse(self, text: str, name: str, owner: str) -> Any:
        """The value of ``--param name=text``, by this schema (``true``/``false``, ``none``, ...)."""
        s = text.strip()
        low = s.lower()
        if self.optional and low in _NONE:
            return None
        try:
            if self.type is bool:
                if low in _TRUE:
                    return True
                if low in _FALSE:
                    return False
                raise ValueError
            if self.type is int:
                value: Any = int(s)
            elif self.type is float:
                value = float(s)
            else:
                value = s
        except ValueError:
            raise PluginError(f"{owner}: parameter {name}={text!r}: expected {self.describe()}") from None
        self.check(value, name, owner)
        return value

    def describe(self) -> str:
        """The schema in a few words: ``int in [0, 1000]``, ``one of a, b``, ``bool``."""
        if self.choices is not None:
            text = "one of " + ", ".join(self.choices)
        else:
            text = self.type.__name__
            if self.low is not None or self.high is not None:
                lo = "(" if self.low_open or self.low is None else "["
                hi = ")" if self.high_open else "]"
                a = "-inf" if self.low is None else _num(self.low)
                b = "inf" if self.high is None else _num(self.high)
                hi = ")" if self.high is None else hi
                text += f" in {lo}{a}, {b}{hi}"
        return text + (" or none" if self.optional else "")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"type", "doc", "choices", "low", "high", "optional", "accepts"}``."""
        return {"type": self.type.__name__, "doc": self.doc, "choices": list(self.choices or []) or None,
                "low": self.low, "high": self.high, "optional": self.optional, "accepts": self.describe()}


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def _np_bool() -> type:
    import numpy as np

    return np.bool_


def parse_untyped(text: str) -> Any:
    """A parameter value without a schema: JSON (``true``, ``3``, ``"a"``, ``null``) else the string."""
    s = text.strip()
    try:
        return json.loads(s)
    except (ValueError, RecursionError):
        return s


class Plugin:
    """Base class of every igl-face plugin.

    Subclasses set ``name`` (short, lower-case, dashes) and ``kind``, write a docstring whose
    first line is the summary, declare each constructor parameter in ``schema``, and may declare
    ``capabilities`` (for example ``soft_handles``, ``surface_handles``, ``rigid_invariant``,
    ``needs_model``) instead of being checked by name. Creating an instance validates every
    declared parameter (``PluginError``), so a bad value fails where it is given, not later.
    """

    name: ClassVar[str] = ""
    kind: ClassVar[str] = ""
    capabilities: ClassVar[frozenset[str]] = frozenset()
    schema: ClassVar[Mapping[str, Param]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None or getattr(init, "_validates", False):
            return

        @functools.wraps(init)
        def __init__(self: Plugin, *args: Any, **kw: Any) -> None:
            init(self, *args, **kw)
            if type(self).__init__ is __init__:  # the most derived constructor validates, once
                self.check_params()

        __init__._validates = True  # type: ignore[attr-defined]
        cls.__init__ = __init__  # type: ignore[method-assign]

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

    @classmethod
    def label(cls) -> str:
        """``"<kind> plugin '<name>'"``, the prefix of this plugin's error messages."""
        return f"{cls.kind} plugin '{cls.name}'"

    @classmethod
    def parse_param(cls, name: str, text: str) -> Any:
        """The value of ``--param name=text`` for this plugin: by its schema, else as JSON."""
        if name not in cls.param_names():
            raise PluginError(
                f"{cls.label()} has no parameter {name!r}; its parameters are: "
                f"{', '.join(cls.param_names()) or 'none'}"
            )
        spec = cls.schema.get(name)
        return spec.parse(text, name, cls.label()) if spec else parse_untyped(text)

    @classmethod
    def parse_params(cls, items: Mapping[str, str]) -> dict[str, Any]:
        """``{name: text}`` -> ``{name: value}`` by ``parse_param``."""
        return {k: cls.parse_param(k, v) for k, v in items.items()}

    def check_params(self) -> None:
        """Raise ``PluginError`` unless every declared parameter's stored value fits its schema."""
        for name, spec in self.schema.items():
            if hasattr(self, name):
                spec.check(getattr(self, name), name, self.label())

    def get_params(self) -> dict[str, Any]:
        """The parameters this instance was built with, by name."""
        return {n: getattr(self, n) for n in self.param_names()}

    def set_params(self, **params: Any) -> Plugin:
        """A new instance with some parameters changed (plugins are values: this one is unchanged).

        Unlike scikit-learn's ``set_params``, which changes the estimator in place, this returns a
        copy, so a plugin shared by several fits or prepared solvers never changes under them.
        """
        unknown = sorted(set(params) - set(self.param_names()))
        if unknown:
            raise PluginError(
                f"{self.label()} has no parameter(s) {', '.join(unknown)}; "
                f"its parameters are: {', '.join(self.param_names()) or 'none'}"
            )
        return type(self)(**{**self.get_params(), **params})

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"
