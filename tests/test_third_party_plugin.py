"""A separately packaged plugin, pip-installed into a fresh venv, is found, conforms and deforms.

``tests/third_party_plugin`` is a complete package (``igl-face-example-plugin``) registering the
deformer ``rbf`` under ``igl_face.deformer``. Its wheel is built as pip builds any source tree (in
an isolated build environment with the setuptools its ``[build-system]`` requires, fetched from the
package index), then installed, without the index, into a throw-away virtual environment that sees
the running environment's packages (igl-face included; ``conftest.inheriting_venv``), never into
the running environment itself.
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

pytestmark = pytest.mark.slow

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{cmd} failed:\n{r.stdout}\n{r.stderr}"
    return r


@pytest.fixture(scope="module")
def venv_python(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("plugin")
    src = tmp / "src"
    shutil.copytree(HERE / "third_party_plugin", src,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)])
    (wheel,) = dist.glob("igl_face_example_plugin-*.whl")
    py = inheriting_venv(tmp / "venv")
    _run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)])
    return py


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV",)}
    env["PYTHONPATH"] = str(ROOT)  # the igl-face under test, whatever the system has installed
    return env


def test_listed_by_the_cli(venv_python, tmp_path):
    r = _run([str(venv_python), "-m", "igl_face", "plugins", "--json"], cwd=tmp_path, env=_env())
    deformers = {d["name"]: d for d in json.loads(r.stdout)["deformer"]}
    assert deformers["rbf"]["summary"] == "Radial basis function space deformation (Botsch and Kobbelt 2005)."
    assert deformers["rbf"]["params"] == {"kernel": "cubic"}
    assert sorted(deformers["rbf"]["capabilities"]) == ["rigid_invariant", "surface_handles"]


def test_conforms_and_deforms(venv_python, tmp_path):
    code = (
        "import json, numpy as np\n"
        "from igl_face import registry\n"
        "from igl_face.testing import check_plugin\n"
        "from igl_face.mesh.samples import sample\n"
        "check_plugin('deformer', 'rbf')\n"
        "mesh, handles = sample('bar')\n"
        "X = registry.create('deformer', 'rbf').deform(mesh, handles)\n"
        "err = float(np.abs(handles.points(X) - handles.targets).max())\n"
        "moved = float(np.linalg.norm(X - mesh.V, axis=1).max())\n"
        "print(json.dumps({'err': err, 'moved': moved, 'diag': mesh.bbox_diagonal,\n"
        "                  'module': registry.get('deformer', 'rbf').__module__}))\n"
    )
    r = _run([str(venv_python), "-c", code], cwd=tmp_path, env=_env())
    out = json.loads(r.stdout)
    assert out["module"] == "igl_face_example_plugin"
    assert out["err"] < 1e-8 * out["diag"]  # the twisted, bent end is reached exactly
    assert out["moved"] > 0.3 * out["diag"]


def test_not_installed_in_the_system_python(venv_python, tmp_path):
    r = _run([sys.executable, "-c", "from igl_face import registry; print(registry.names('deformer'))"],
             cwd=tmp_path, env=_env())
    assert "'rbf'" not in r.stdout
