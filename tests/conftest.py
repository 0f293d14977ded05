"""Shared test helpers: locating the shared data set.

A test that needs ``IGL_FACE_DATA`` calls ``data_path(rel)``: where the data is absent it skips
with the reason, except under CI (``CI=true``), where absence is a failure.
"""

from __future__ import annotations

import os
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


@pytest.fixture
def data_dir() -> Path:
    """The shared data folder (skips, or fails under CI, when absent)."""
    return data_path(".")


@pytest.fixture
def sample_mesh_dir() -> Path:
    """The project's own generated sample meshes."""
    return ROOT / "meshes"
