"""Conformance checks for model loader plugins (kind ``model``): loading succeeds with a valid
model or fails with one clear ``ModelError``, and a missing file is named in the error.

Kept in its own module and functions so that further model checks can sit beside it.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from igl_face.errors import ModelError
from igl_face.fitting.landmarks import N_IBUG68
from igl_face.fitting.model import MorphableModel
from igl_face.registry import registry
from igl_face.testing import check


@check("model")
def check_model_loader_loads_or_fails_cleanly(kind: str, name: str) -> None:
    """With its defaults the loader returns a consistent ``MorphableModel`` or raises ``ModelError``
    with a one-line message (a model that is not installed is an expected state, not a crash)."""
    try:
        m = registry.create(kind, name).load()
    except ModelError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, f"ModelError message must be one non-empty line, got {msg!r}"
        return
    assert isinstance(m, MorphableModel), f"load() returned {type(m).__name__}, not a MorphableModel"
    assert m.landmark_vertices.shape == (N_IBUG68,)
    assert m.identity_basis.shape == (3 * m.n_vertices, m.n_identity) and np.all(m.identity_std > 0)
    assert (m.texcoords is None or m.texcoords.shape == (m.n_vertices, 2))
    assert (m.albedo is None or m.albedo.shape == (m.n_vertices, 3))


@check("model")
def check_model_loader_names_a_missing_file(kind: str, name: str) -> None:
    """A loader with a ``path`` parameter raises ``ModelError`` naming a path that does not exist."""
    cls = registry.get(kind, name)
    if "path" not in cls.param_names():
        return
    with tempfile.TemporaryDirectory() as tmp:
        missing = Path(tmp) / "no-such-model-file"
        try:
            registry.create(kind, name, path=str(missing)).load()
        except ModelError as exc:
            assert "no-such-model-file" in str(exc), f"the error does not name the missing file: {exc}"
        else:
            raise AssertionError("loading a file that does not exist did not raise ModelError")
