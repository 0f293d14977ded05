"""The layering the registry relies on: the core never imports a plugin, and no plugin imports
another (shared code lives in the core), so any plugin can be swapped or removed alone."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", sorted((ROOT / "igl_face").rglob("*.py")), ids=lambda p: p.name)
def test_core_imports_no_plugin(path):
    bad = {m for m in _imports(path) if m.split(".")[0] == "igl_face_plugins"}
    assert not bad, f"{path.relative_to(ROOT)} imports plugin module(s) {sorted(bad)}"


@pytest.mark.parametrize("path", sorted((ROOT / "plugins").glob("*.py")), ids=lambda p: p.name)
def test_plugin_imports_no_other_plugin(path):
    bad = {m for m in _imports(path) if m.split(".")[0] == "igl_face_plugins"}
    assert not bad, f"{path.relative_to(ROOT)} imports plugin module(s) {sorted(bad)}"


def test_every_plugin_file_is_registered():
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    for path in (ROOT / "plugins").glob("*.py"):
        if path.name == "__init__.py":
            continue
        assert f"igl_face_plugins.{path.stem}:" in text, f"plugins/{path.name} has no entry point"
