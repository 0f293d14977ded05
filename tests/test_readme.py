"""The README's Python tour runs as written, from a folder that is not the checkout."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import data_path

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.needs_data


def test_readme_tour_runs_from_any_folder(tmp_path):
    data_path("sfm/sfm_shape_3448.bin")
    data_path("faces/image_0010.pts")
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no python block"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, "-c", blocks[0]], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "arap" in r.stdout


def test_samples_come_from_the_checkout_when_there_is_one():
    from igl_face.mesh.samples import samples_dir

    assert samples_dir() == ROOT / "meshes"
