"""The one ``--param`` syntax of every command: ``NAME=VALUE``, or ``OWNER.NAME=VALUE`` where a
command runs several plugins; each value is read by the plugin's declared schema
(``Param.parse``: ``true``/``false``, numbers, ``none``, choices), the same in every command."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from igl_face.errors import PluginError
from igl_face.registry import registry


def split_param(item: str, qualified: bool = False) -> tuple[str | None, str, str]:
    """``"k=v"`` -> ``(None, "k", "v")``; with ``qualified``, ``"owner.k=v"`` -> ``("owner", "k", "v")``."""
    key, sep, value = item.partition("=")
    key = key.strip()
    form = "OWNER.NAME=VALUE" if qualified else "NAME=VALUE"
    if not sep or not key:
        raise PluginError(f"--param {item!r}: expected {form}")
    if not qualified:
        return None, key, value
    owner, dot, name = (x.strip() for x in key.partition("."))
    if not dot or not owner or not name:
        raise PluginError(f"--param {item!r}: expected {form}")
    return owner, name, value


def plugin_params(kind: str, name: str, items: Iterable[str]) -> dict[str, Any]:
    """``--param NAME=VALUE`` items for plugin ``name`` of ``kind``, parsed by its schema."""
    cls = registry.get(kind, name)
    texts: dict[str, str] = {}
    for item in items:
        _, key, value = split_param(item)
        texts[key] = value
    return cls.parse_params(texts)


def grouped_params(items: Iterable[str]) -> dict[str, dict[str, str]]:
    """``--param OWNER.NAME=VALUE`` items grouped by owner, values still text."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        owner, key, value = split_param(item, qualified=True)
        out.setdefault(owner or "", {})[key] = value
    return out


def schema_help(kind: str, name: str, indent: str = "  ") -> str:
    """Lines ``name=default  accepts: doc`` for every parameter of a plugin, for ``--help``."""
    d = registry.describe(kind, name)
    lines = []
    for key, default in d["params"].items():
        spec = d["schema"].get(key)
        head = f"{indent}{key}={_text(default)}"
        lines.append(f"{head}  {spec['doc']} [{spec['accepts']}]" if spec else head)
    return "\n".join(lines) or f"{indent}(no parameters)"


def _text(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)
