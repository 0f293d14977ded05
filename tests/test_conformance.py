"""Every registered plugin, built-in or third-party, passes every conformance check of its kind."""

from __future__ import annotations

import pytest

from igl_face.registry import registry
from igl_face.testing import all_cases

CASES = all_cases()


@pytest.mark.parametrize(("kind", "name", "check"), CASES, ids=[f"{k}-{n}-{c.__name__}" for k, n, c in CASES])
def test_conformance(kind, name, check):
    check(kind, name)


def test_every_declared_plugin_loads():
    """An entry point that fails to import is a packaging bug: name each one with its error."""
    failures = [f"{f.kind} '{f.name}' ({f.target}): {f.error}" for f in registry.failures()]
    assert not failures, "plugins failed to load:\n" + "\n".join(failures)
