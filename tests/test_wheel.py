"""The built wheel, installed in a fresh virtual environment, is complete: every plugin and the CLI work.

The wheel is built as pip builds any source tree, in an isolated build environment holding what
``[build-system] requires`` names (setuptools >= 77, fetched from the package index like every
``pip install``), never with whatever setuptools the running venv happens to have. The test venv
sees the running environment's packages (``conftest.inheriting_venv``) so nothing else is downloaded;
the wheel is installed without dependencies and must shadow the editable development install.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import inheriting_venv

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as the tomli package (a dependency there)
    import tomli as tomllib

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
IGNORE = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
                                ".ruff_cache", "tests", "benchmarks", "igl-face-demo", "out", "demo-out")


def _run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{cmd} failed:\n{r.stdout}\n{r.stderr}"
    return r


def declared_entry_points() -> dict[str, list[str]]:
    """``{kind: [name, ...]}`` from pyproject.toml's ``igl_face.*`` entry-point groups."""
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    groups = doc["project"]["entry-points"]
    return {g.split(".", 1)[1]: sorted(eps) for g, eps in groups.items() if g.startswith("igl_face.")}


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=IGNORE)  # build from a copy: no build/ in the shared tree
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)])
    (wheel,) = dist.glob("igl_face-*.whl")
    env_dir = tmp / "venv"
    py = inheriting_venv(env_dir)
    bindir = py.parent
    _run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)])
    work = tmp / "elsewhere"
    work.mkdir()
    return {"python": py, "bin": bindir, "cwd": work, "root": env_dir, "wheel": wheel}


def _env(v):
    env = {k: val for k, val in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["IGL_FACE_CACHE"] = str(v["cwd"] / "cache")
    return env


def test_wheel_contains_every_package(venv):
    import zipfile

    names = zipfile.ZipFile(venv["wheel"]).namelist()
    for pkg in ("igl_face/__init__.py", "igl_face/cli/__init__.py", "igl_face/cli/plugins.py",
                "igl_face/py.typed", "igl_face_plugins/__init__.py"):
        assert pkg in names, f"{pkg} is missing from the wheel"
    for src in sorted((ROOT / "igl_face").rglob("*.py")):
        rel = src.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel} is missing from the wheel"


def test_installed_copy_shadows_the_checkout(venv):
    code = ("import igl_face, igl_face.cli, igl_face_plugins\n"
            "for m in (igl_face, igl_face.cli, igl_face_plugins): print(m.__file__)")
    r = _run([str(venv["python"]), "-c", code], cwd=venv["cwd"], env=_env(venv))
    for line in r.stdout.split():
        p = Path(line).resolve()
        assert venv["root"].resolve() in p.parents, f"imported from {p}, not from the venv"
        assert ROOT not in p.parents


def test_every_declared_entry_point_is_listed(venv):
    r = _run([str(venv["bin"] / "igl-face"), "plugins", "--json"], cwd=venv["cwd"], env=_env(venv))
    listed = {k: sorted(d["name"] for d in v) for k, v in json.loads(r.stdout).items()}
    for kind, names in declared_entry_points().items():
        missing = sorted(set(names) - set(listed.get(kind, [])))
        assert not missing, f"{kind} plugins declared but not listed: {missing}\n{r.stderr}"
    assert "failed to load" not in r.stderr, r.stderr


def test_demo_generates_samples_without_a_checkout(venv):
    out = venv["cwd"] / "demo"
    r = _run([str(venv["bin"] / "igl-face"), "demo", "--out", str(out), "--steps", "samples,simplify"],
             cwd=venv["cwd"], env=_env(venv))
    assert (out / "samples" / "bar.obj").is_file() and (out / "bar-coarse.obj").is_file(), r.stdout
    code = "from igl_face.mesh.samples import samples_dir; print(samples_dir())"
    r = _run([str(venv["python"]), "-c", code],
             cwd=venv["cwd"], env=_env(venv))
    assert Path(r.stdout.strip()) == venv["cwd"] / "cache" / "samples"
