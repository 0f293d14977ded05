"""Regression tests across deformation methods in a few lines of pytest.

::

    from igl_face.testing import assert_matches_reference

    def test_my_methods_did_not_move():
        mesh, handles = my_case()
        assert_matches_reference(mesh, handles, "references/my-case.json",
                                 methods=["arap", "arap@iterations=50", "my-deformer"])

fails, naming each method that moved beyond the reference's tolerance and by how much (or whose
status changed: it no longer applies, crashes, misses its handles). References are written on
purpose: ``pytest --igl-face-update-references`` (the pytest plugin that igl-face registers through
pytest's ``pytest11`` entry point), ``IGL_FACE_UPDATE_REFERENCES=1``, ``update=True``, or the
command line ``igl-face compare MESH --handles H --write-reference REF.json``; the format is
``igl_face.deform.reference``'s. A relative ``reference`` path is taken from the current folder;
the ``igl_face_reference`` fixture resolves it beside the test file instead.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

UPDATE_ENV = "IGL_FACE_UPDATE_REFERENCES"
_update = {"on": False}


def set_update_references(on: bool) -> None:
    """Rewrite references instead of checking them (the pytest option ``--igl-face-update-references``)."""
    _update["on"] = bool(on)


def updating_references() -> bool:
    """Whether references are being rewritten (the pytest option, or ``IGL_FACE_UPDATE_REFERENCES=1``)."""
    return _update["on"] or os.environ.get(UPDATE_ENV, "") not in ("", "0")


def assert_matches_reference(
    mesh: Any,
    handles: Any,
    reference: str | os.PathLike[str],
    *,
    methods: Sequence[Any] | None = None,
    tolerance: float | None = None,
    update: bool | None = None,
    case: str = "",
    store: str = "vertices",
) -> Any:
    """Assert that every method's result on ``mesh`` and ``handles`` matches ``reference``.

    Parameters
    ----------
    mesh, handles : the case (``igl_face.Mesh``, ``igl_face.Handles``)
    reference : the reference JSON file
    methods : names or variants (``"arap@iterations=50"``); default: the reference's methods
        (when writing one: every registered deformer)
    tolerance : largest allowed vertex distance relative to the bounding-box diagonal (default:
        the reference's, ``1e-6``)
    update : write the reference instead of checking it (default: ``updating_references()``)
    store : what a written reference keeps: ``"vertices"`` (float32; a distance per vertex) or
        ``"sketch"`` (a random projection: for meshes whose licence forbids copying them)

    Returns
    -------
    The new ``ComparisonReport``. Raises ``AssertionError`` naming each method that moved (and
    by how much), whose status changed, or that has no reference; and when the reference file
    does not exist and ``update`` is off.
    """
    from igl_face.deform.compare import compare
    from igl_face.deform.reference import (
        DEFAULT_TOLERANCE,
        check_reference,
        load_reference,
        reference_methods,
        write_reference,
    )

    path = Path(reference)
    if update if update is not None else updating_references():
        if methods is None and path.exists():
            methods = reference_methods(load_reference(path))
        report = compare(mesh, handles, methods=methods, case=case or path.stem, timing=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_reference(report, path, tolerance=DEFAULT_TOLERANCE if tolerance is None else tolerance,
                        store=store)
        return report
    if not path.exists():
        raise AssertionError(f"no reference {os.fspath(path)!r}; create it on purpose with "
                             "`pytest --igl-face-update-references` (or IGL_FACE_UPDATE_REFERENCES=1)")
    report, devs = check_reference(mesh, handles, path, methods=methods, tolerance=tolerance, case=case)
    bad = [d for d in devs if d.failed]
    if bad:
        raise AssertionError(
            f"{len(bad)} of {len(devs)} methods no longer match {os.fspath(path)!r}:\n  "
            + "\n  ".join(d.message for d in bad)
            + "\nif the change is meant, rewrite the reference with `pytest --igl-face-update-references`"
        )
    return report
