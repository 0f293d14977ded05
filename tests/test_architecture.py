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


CORE_MAX_LINES = 600


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


@pytest.mark.parametrize("path", sorted((ROOT / "igl_face").rglob("*.py")), ids=_rel)
def test_core_modules_stay_small(path):
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= CORE_MAX_LINES, f"{path.relative_to(ROOT)} has {n} lines (split it at its natural steps)"


@pytest.mark.parametrize("path", sorted((ROOT / "igl_face").rglob("__init__.py")),
                         ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_every_subpackage_says_what_lives_there(path):
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    assert doc and len(doc.split()) >= 8, f"{_rel(path)} needs a docstring saying what lives there"


DEPRECATED = {  # former module -> (a name it exported, its new home)
    "igl_face.stages": ("CameraStage", "igl_face.fitting.stages"),
    "igl_face.model": ("ModelLoader", "igl_face.fitting.model"),
    "igl_face.quadratic": ("ConstrainedQuadratic", "igl_face.deform.quadratic"),
    "igl_face.energies": ("arap_energy", "igl_face.deform.arap"),
    "igl_face.rotations": ("fit_rotations", "igl_face.deform.rotations"),
}


@pytest.mark.parametrize("old", sorted(DEPRECATED))
def test_former_module_names_still_import_with_a_warning(old):
    import importlib
    import sys

    name, new = DEPRECATED[old]
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=old.replace(".", r"\.")):
        mod = importlib.import_module(old)
    assert getattr(mod, name) is getattr(importlib.import_module(new), name)


def test_former_deform_module_names_are_the_package_names():
    from igl_face.deform import Deformer, PreparedDeformation, check_inputs
    from igl_face.deform.deformer import Deformer as D
    from igl_face.deform.deformer import PreparedDeformation as P
    from igl_face.deform.deformer import check_inputs as c

    assert (Deformer, PreparedDeformation, check_inputs) == (D, P, c)
