"""Shared test helpers: locating the shared data set, making throw-away virtual environments.

A test that needs ``IGL_FACE_DATA`` calls ``data_path(rel)``: where the data is absent it skips
with the reason, except under CI (``CI=true``), where absence is a failure.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _under_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def data_path(rel: str) -> Path:
    """``$IGL_FACE_DATA/rel``; skips the test (fails under CI) when it is not there."""
    d = os.environ.get("IGL_FACE_DATA")
    if not d:
        reason = "IGL_FACE_DATA is not set (point it at the shared data folder)"
    else:
        p = Path(d).expanduser() / rel
        if p.exists():
            return p
        reason = f"{rel} not found under IGL_FACE_DATA={d}"
    if _under_ci():
        pytest.fail(f"CI needs the shared data: {reason}")
    pytest.skip(reason)


def _data_state() -> dict[str, tuple[int, int]]:
    d = os.environ.get("IGL_FACE_DATA")
    if not d or not Path(d).is_dir():
        return {}
    files = (p for p in sorted(Path(d).rglob("*")) if p.is_file())
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in files}


@pytest.fixture(scope="session", autouse=True)
def _shared_data_stays_untouched():
    """No test may write into the shared data set (it is read-only by licence and for the others)."""
    before = _data_state()
    yield
    after = _data_state()
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    assert not changed, f"the test run changed files of IGL_FACE_DATA: {changed[:5]}"


@pytest.fixture
def data_dir() -> Path:
    """The shared data folder (skips, or fails under CI, when absent)."""
    return data_path(".")


@pytest.fixture
def sample_mesh_dir() -> Path:
    """The project's own generated sample meshes."""
    return ROOT / "meshes"


def inheriting_venv(env_dir: Path) -> Path:
    """A new virtual environment at ``env_dir`` that sees the packages of the running one; its python.

    ``--system-site-packages`` would expose the base interpreter's packages, which in a fresh
    ``python3 -m venv`` (the README's set-up) hold none of igl-face's dependencies. Instead the new
    environment's own site-packages come first (what is installed into it shadows the rest), then
    every site directory of the running interpreter, added as ``site.addsitedir`` adds them (their
    ``.pth`` files, such as an editable install's, included), so nothing has to be downloaded.
    """
    r = subprocess.run([sys.executable, "-m", "venv", str(env_dir)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, f"cannot make a venv at {env_dir}:\n{r.stdout}\n{r.stderr}"
    py = env_dir / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    own = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                         capture_output=True, text=True, timeout=60, check=True).stdout.strip()
    outer = [p for p in sys.path if Path(p).name in ("site-packages", "dist-packages") and Path(p).is_dir()]
    lines = [f"import site; site.addsitedir({p!r})" for p in outer]
    (Path(own) / "_igl_face_test_outer_env.pth").write_text("\n".join(lines) + "\n")
    return py
