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


# ---- Python 3.10, the oldest interpreter requires-python admits ---------------------------------
# No 3.10 interpreter can be installed here, so 3.10 is held by ruff's target-version (syntax) and
# this check (the standard library). Modules and names added to the standard library after 3.10:
NEWER_MODULES = {
    "tomllib": "3.11 (on 3.10 import tomli, a dependency there)",
    "wsgiref.types": "3.11",
    "annotationlib": "3.14",
    "compression": "3.14",
    "string.templatelib": "3.14",
    "concurrent.interpreters": "3.14",
}
NEWER_NAMES = {
    "typing": {
        "Self": "3.11", "LiteralString": "3.11", "Never": "3.11", "assert_never": "3.11",
        "assert_type": "3.11", "reveal_type": "3.11", "TypeVarTuple": "3.11", "Unpack": "3.11",
        "Required": "3.11", "NotRequired": "3.11", "dataclass_transform": "3.11",
        "get_overloads": "3.11", "clear_overloads": "3.11", "override": "3.12",
        "TypeAliasType": "3.12", "ReadOnly": "3.13", "TypeIs": "3.13", "NoDefault": "3.13",
    },
    "datetime": {"UTC": "3.11"},
    "enum": {"StrEnum": "3.11", "ReprEnum": "3.11", "EnumCheck": "3.11", "verify": "3.11",
             "member": "3.11", "nonmember": "3.11", "global_enum": "3.11"},
    "contextlib": {"chdir": "3.11"},
    "hashlib": {"file_digest": "3.11"},
    "operator": {"call": "3.11"},
    "math": {"cbrt": "3.11", "exp2": "3.11", "sumprod": "3.12"},
    "itertools": {"batched": "3.12"},
    "asyncio": {"TaskGroup": "3.11", "timeout": "3.11", "Runner": "3.11"},
    "warnings": {"deprecated": "3.13"},
    "copy": {"replace": "3.13"},
}
PY310_TREES = ("igl_face", "plugins", "tests", "benchmarks", "meshes")


def _catches_import_error(handler: ast.ExceptHandler) -> bool:
    names = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
    return handler.type is None or any(
        isinstance(n, ast.Name) and n.id in ("ImportError", "ModuleNotFoundError", "AttributeError",
                                             "Exception")
        for n in names)


def _requires_newer(test: ast.expr) -> bool:
    """``sys.version_info >= (3, 11)`` or later (``TYPE_CHECKING`` too): the branch never runs on 3.10."""
    if isinstance(test, ast.Name | ast.Attribute) and (getattr(test, "id", None) == "TYPE_CHECKING"
                                                       or getattr(test, "attr", None) == "TYPE_CHECKING"):
        return True
    if not (isinstance(test, ast.Compare) and len(test.ops) == 1
            and isinstance(test.ops[0], ast.GtE | ast.Gt)):
        return False
    left, right = test.left, test.comparators[0]
    if not (isinstance(left, ast.Attribute) and left.attr == "version_info"):
        return False
    try:
        version = tuple(ast.literal_eval(right))
    except ValueError:
        return False
    return version > (3, 10) if isinstance(test.ops[0], ast.GtE) else version >= (3, 10)


def py310_violations(source: str, filename: str = "<source>") -> list[str]:
    """Each unguarded use of a standard-library module or name that Python 3.10 lacks, one line each.

    Guarded means: inside a ``try`` that catches ``ImportError`` (or ``ModuleNotFoundError``,
    ``AttributeError``), or in the branch of ``if sys.version_info >= (3, 11)`` (or later), or of
    ``if TYPE_CHECKING``.
    """
    out: list[str] = []
    aliases: dict[str, str] = {}  # local name -> module, for `import typing as t; t.Self`

    def where(node: ast.AST) -> str:
        return f"{filename}:{getattr(node, 'lineno', '?')}"

    def check_module(mod: str, node: ast.AST) -> None:
        for new, since in NEWER_MODULES.items():
            if mod == new or mod.startswith(new + "."):
                out.append(f"{where(node)}: imports {mod} (Python {since})")

    def visit(node: ast.AST, guarded: bool) -> None:
        if isinstance(node, ast.Try | getattr(ast, "TryStar", ast.Try)):
            body_guarded = guarded or any(_catches_import_error(h) for h in node.handlers)
            for n in node.body:
                visit(n, body_guarded)
            for n in [*node.handlers, *node.orelse, *node.finalbody]:
                visit(n, guarded)
            return
        if isinstance(node, ast.If):
            visit(node.test, guarded)
            for n in node.body:
                visit(n, guarded or _requires_newer(node.test))
            for n in node.orelse:
                visit(n, guarded)
            return
        if isinstance(node, ast.Import):
            for a in node.names:
                if not guarded:
                    check_module(a.name, node)
                if a.name in NEWER_NAMES:
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and not guarded:
            check_module(node.module, node)
            for a in node.names:
                if a.name in NEWER_NAMES.get(node.module, {}):
                    since = NEWER_NAMES[node.module][a.name]
                    out.append(f"{where(node)}: imports {node.module}.{a.name} (Python {since})")
                check_module(f"{node.module}.{a.name}", node)
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and not guarded
              and node.value.id in aliases and node.attr in NEWER_NAMES[aliases[node.value.id]]):
            mod = aliases[node.value.id]
            out.append(f"{where(node)}: uses {mod}.{node.attr} (Python {NEWER_NAMES[mod][node.attr]})")
        for child in ast.iter_child_nodes(node):
            visit(child, guarded)

    visit(ast.parse(source, filename=filename), False)
    return out


def _py310_files() -> list[Path]:
    files = [p for d in PY310_TREES for p in sorted((ROOT / d).rglob("*.py"))]
    return [p for p in files if "build" not in p.relative_to(ROOT).parts]


@pytest.mark.parametrize("path", _py310_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_runs_on_python_310(path):
    """No module imports a standard-library module or name that Python 3.10 lacks, unguarded."""
    bad = py310_violations(path.read_text(encoding="utf-8"), path.relative_to(ROOT).as_posix())
    assert not bad, "\n".join(bad)


def test_the_python_310_check_finds_what_it_must():
    assert py310_violations("import tomllib\n")
    assert py310_violations("from tomllib import loads\n")
    assert py310_violations("def f():\n    import tomllib\n")
    assert py310_violations("from typing import Self\n")
    assert py310_violations("import typing\nx: typing.Self\n")
    assert py310_violations("from datetime import UTC\n")
    assert py310_violations("import sys\nif sys.version_info >= (3, 10):\n    import tomllib\n")
    assert py310_violations("try:\n    import tomllib\nexcept ValueError:\n    pass\n")
    fallback = "try:\n    import tomllib\nexcept ModuleNotFoundError:\n    import tomli as tomllib\n"
    assert not py310_violations(fallback)
    versioned = ("import sys\nif sys.version_info >= (3, 11):\n    import tomllib\n"
                 "else:\n    import tomli as tomllib\n")
    assert not py310_violations(versioned)
    assert not py310_violations("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                "    from typing import Self\n")
    assert not py310_violations("import tomli\nimport datetime\nx = datetime.timezone.utc\n")


def test_no_machine_paths():
    """Data is found through IGL_FACE_DATA (igl_face.data), never through one machine's absolute path."""
    import re
    import subprocess

    r = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip("not a git checkout")
    machine = re.compile(r"(?<![\w.~$)}-])/(?:work|home|root|Users|mnt|srv|opt/data)/")
    bad = []
    for rel in r.stdout.split():
        p = ROOT / rel
        if p.suffix not in (".py", ".md", ".toml", ".txt", ".json", ".cfg", "") or not p.is_file():
            continue
        if p.suffix == ".json" and p.stat().st_size > 100_000:
            continue
        for no, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if machine.search(line):
                bad.append(f"{rel}:{no}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_importing_the_kernels_leaves_numba_configured_as_it_was():
    import subprocess
    import sys

    code = ("import numba; before = list(numba.config.THREADING_LAYER_PRIORITY); "
            "import igl_face.deform.rotations, igl_face.deform.arap, igl_face.deform.laplacian; "
            "now = list(numba.config.THREADING_LAYER_PRIORITY); assert now == before, now")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def test_compiled_kernels_are_cached_outside_the_installed_sources(tmp_path):
    import subprocess
    import sys

    env = {k: v for k, v in __import__("os").environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    code = "import igl_face, numba, os; print(numba.config.CACHE_DIR)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == str(tmp_path / "igl-face" / "numba")
