"""The plugin registry: discovery through entry points, broken plugins, errors, describe, the CLI."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from igl_face import Handles
from igl_face.cli import main
from igl_face.errors import PluginError
from igl_face.mesh.samples import sample
from igl_face.registry import KINDS, Registry, registry

FAKE_MODULE = '''
"""Toy plugins for the registry tests."""
import numpy as np
from igl_face.deform import Deformer, PreparedDeformation


class _Prepared(PreparedDeformation):
    def __init__(self, mesh, handles, scale):
        self.mesh, self.handles, self.scale = mesh, handles, scale

    def solve(self, targets, initial=None):
        t = self.handles.check_targets(targets)
        shift = (t - self.handles.points(self.mesh.V)).mean(axis=0)
        return np.asarray(self.mesh.V) + self.scale * shift


class MeanShift(Deformer):
    """Translate the whole mesh by the mean handle displacement (a toy)."""

    name = "mean-shift"
    capabilities = frozenset({"surface_handles", "rigid_invariant"})

    def __init__(self, *, scale: float = 1.0):
        self.scale = scale

    def prepare(self, mesh, handles):
        if self.scale <= 0:
            raise ValueError("scale must be positive")
        return _Prepared(mesh, handles, self.scale)


class NotAPlugin:
    """Not derived from Plugin."""
'''

BROKEN_MODULE = "raise ImportError('this plugin needs a library that is not installed')\n"


@pytest.fixture
def fake_dist(tmp_path, monkeypatch):
    """A temporary installed distribution declaring a good, a broken and a wrong entry point."""
    (tmp_path / "toy_plugins.py").write_text(FAKE_MODULE)
    (tmp_path / "toy_broken.py").write_text(BROKEN_MODULE)
    info = tmp_path / "toy_plugins-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-plugins\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent("""
        [igl_face.deformer]
        mean-shift = toy_plugins:MeanShift
        broken = toy_broken:Thing
        wrong = toy_plugins:NotAPlugin
        [igl_face.camera]
        mean-shift-camera = toy_plugins:MeanShift
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.reload()
    yield Registry()
    registry.reload()


def test_discovers_entry_points_and_reports_failures(fake_dist):
    reg = fake_dist
    assert "mean-shift" in reg.names("deformer")
    failed = {(f.kind, f.name): f for f in reg.failures()}
    assert "ImportError" in failed["deformer", "broken"].error
    assert "not installed" in failed["deformer", "broken"].error
    assert "not an igl_face Plugin" in failed["deformer", "wrong"].error
    assert "declares kind 'deformer'" in failed["camera", "mean-shift-camera"].error
    assert "broken" not in reg.names("deformer") and "wrong" not in reg.names("deformer")
    with pytest.raises(PluginError, match="failed to load: ImportError"):
        reg.get("deformer", "broken")


def test_unknown_name_lists_available_and_closest(fake_dist):
    with pytest.raises(PluginError) as exc:
        fake_dist.get("deformer", "mean-shfit")
    msg = str(exc.value)
    assert "did you mean 'mean-shift'" in msg
    assert "mean-shift" in msg.split("Available:")[1]


def test_unknown_kind():
    with pytest.raises(PluginError, match="did you mean 'deformer'"):
        Registry().names("deformr")
    with pytest.raises(PluginError, match="Kinds: "):
        Registry().get("nothing-like-it", "x")


def test_create_and_describe(fake_dist):
    d = fake_dist.describe("deformer", "mean-shift")
    assert d == {
        "name": "mean-shift", "kind": "deformer",
        "summary": "Translate the whole mesh by the mean handle displacement (a toy).",
        "params": {"scale": 1.0}, "schema": {}, "capabilities": ["rigid_invariant", "surface_handles"],
    }
    json.dumps(d)
    obj = fake_dist.create("deformer", "mean-shift", scale=2.0)
    assert obj.get_params() == {"scale": 2.0}
    with pytest.raises(PluginError, match=r"no parameter.*alpha.*its parameters are: scale"):
        fake_dist.create("deformer", "mean-shift", alpha=1)
    mesh, handles = sample("plane")
    V = obj.deform(mesh, handles)
    shift = (handles.targets - handles.points(mesh.V)).mean(axis=0)
    assert np.allclose(V, mesh.V + 2 * shift)


def test_runtime_register(fake_dist):
    from toy_plugins import MeanShift

    reg = Registry()
    reg.register(MeanShift, name="shift-again")
    assert "shift-again" in reg.names("deformer")
    reg.unregister("deformer", "shift-again")
    assert "shift-again" not in reg.names("deformer")
    with pytest.raises(PluginError):
        reg.register(MeanShift, kind="camera")


def test_plugins_cli_json_shape(capsys, fake_dist):
    assert main(["plugins", "--json"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert set(doc) == set(KINDS)
    for kind, items in doc.items():
        assert isinstance(items, list)
        for item in items:
            assert {"name", "summary", "params"} <= set(item) and isinstance(item["params"], dict), kind
    assert {"name": "mean-shift",
            "summary": "Translate the whole mesh by the mean handle displacement (a toy).",
            "params": {"scale": 1.0}, "schema": {},
            "capabilities": ["rigid_invariant", "surface_handles"]} in doc["deformer"]
    assert "deformer plugin 'broken'" in out.err and "failed to load" in out.err


def test_plugins_cli_table(capsys, fake_dist):
    assert main(["plugins", "--kind", "deformer"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ["KIND", "NAME", "SUMMARY,"]
    assert any(line.split()[:2] == ["deformer", "mean-shift"] for line in out.splitlines()[1:])


def test_broken_plugin_does_not_break_the_others(fake_dist):
    """Every plugin that loads can still be created and used while a sibling fails to import."""
    mesh = sample("sphere")[0]
    h = Handles.at_rest(mesh.V, [0, 1])
    d = fake_dist.create("deformer", "mean-shift")
    assert np.allclose(d.deform(mesh, h), mesh.V)
