"""The igl-face pytest plugin, registered through pytest's own ``pytest11`` entry point.

Adds the option ``--igl-face-update-references`` (rewrite the references that
``igl_face.testing.assert_matches_reference`` checks, on purpose, after a change meant to alter
results) and the fixture ``igl_face_reference``, which checks a case against a reference file
named relative to the test file's folder::

    def test_bar(igl_face_reference):
        mesh = igl_face.load_mesh("bar.obj")
        handles = igl_face.Handles.load("bar-handles.json", mesh.V, mesh.F)
        igl_face_reference(mesh, handles, "references/bar.json", methods=["arap", "laplacian"])
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("igl-face")
    group.addoption("--igl-face-update-references", action="store_true", default=False,
                    help="rewrite igl-face regression references instead of checking them")


def pytest_configure(config: pytest.Config) -> None:
    if config.getoption("--igl-face-update-references", default=False):
        from igl_face.testing.reference import set_update_references

        set_update_references(True)


def pytest_report_header(config: pytest.Config) -> str | None:
    if config.getoption("--igl-face-update-references", default=False):
        return "igl-face: rewriting regression references (--igl-face-update-references)"
    return None


@pytest.fixture
def igl_face_reference(request: pytest.FixtureRequest) -> Callable[..., Any]:
    """``check(mesh, handles, reference, methods=..., tolerance=...)``: ``assert_matches_reference``
    with ``reference`` relative to the test file's folder."""
    from igl_face.testing.reference import assert_matches_reference

    here = Path(str(request.node.path)).parent

    def check(mesh: Any, handles: Any, reference: str, **kw: Any) -> Any:
        return assert_matches_reference(mesh, handles, here / reference, **kw)

    return check
