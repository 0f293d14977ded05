"""A generated corpus of hostile inputs: every command against every kind of bad input.

Each case runs one ``igl-face`` command (in this process, under an alarm so that a hang fails the
case instead of the run) with exactly one thing wrong, and asserts the rules of the project's
developer guide: exit status 2, one line ``igl-face: error: ...`` on stderr, no traceback, and no
new file anywhere under the case's folder (no output, no empty output folder, no temporary left),
with every input unchanged. The kinds of bad input:

- input files: missing, a folder, a symlink to ``/dev/zero``, a FIFO, larger than the input limit
  (``IGL_FACE_MAX_INPUT_BYTES``), empty, garbage bytes, JSON nested 100,000 deep (handles, landmarks);
- outputs: a folder (or, for folder outputs, a file) in the way, an unknown extension, an input as
  the output, two outputs naming one file (``--preview`` = ``--out``), a parent that is a file, a
  missing parent folder;
- numeric options: NaN, infinities, negatives, zero where meaningless, absurd sizes, text, and
  iteration counts beyond their documented bound;
- values: handle targets of 1e300 (in a file and through ``--move``), drags off the photo,
  landmarks of another image.

Every command's unchanged base case is run first and must succeed (exit 0), so that each hostile
case fails because of its one change. The photo commands need the shared data (the model and the
sample photo) and skip without it.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from igl_face.cli import main
from igl_face.errors import IglFaceError
from igl_face.fitting.model_io import clear_model_cache

TIMEOUT = 60  # seconds per case: a case that takes longer hangs
URL = {"sfm": ""}  # the loopback server's address, for fetch-model (set by the server fixture)

pytestmark = pytest.mark.filterwarnings("error")  # a warning would be a second line on stderr


# ---- the inputs ---------------------------------------------------------------------------------
def _have_data() -> bool:
    d = os.environ.get("IGL_FACE_DATA")
    return bool(d) and (Path(d) / "sfm" / "sfm_shape_3448.bin").is_file() and (
        Path(d) / "faces" / "image_0010.png").is_file()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """Valid inputs for every command: sample meshes with handles, a photo and landmarks, a model."""
    from igl_face.fitting.model_io import save_model_npz
    from igl_face.mesh.samples import write_samples
    from igl_face.testing.model import synthetic_model

    d = tmp_path_factory.mktemp("inputs")
    write_samples(d)
    save_model_npz(synthetic_model(), d / "model.npz")
    if _have_data():
        faces = Path(os.environ["IGL_FACE_DATA"]) / "faces"
        for name in ("image_0010.png", "image_0010.pts"):
            shutil.copy(faces / name, d / name)
        for p in (d / "image_0010.png", d / "image_0010.pts"):
            p.chmod(0o644)
    return d


@dataclass
class Command:
    """A command line with named slots: ``{name}`` is replaced by the case's value of that slot."""

    name: str
    argv: list[str]
    inputs: dict[str, str]  # slot -> file name in the inputs folder
    outputs: dict[str, str] = field(default_factory=dict)  # slot -> output name (file or folder/)
    numbers: dict[str, list[str]] = field(default_factory=dict)  # option -> bad values
    needs_data: bool = False


FLOATS = ["nan", "inf", "-inf", "-5", "1e300", "abc"]
COUNTS = ["-1", "1000000000000", "2.5", "abc", "nan"]
NOSE = "672,360"  # a point on image_0010's face (the nose)
DRAG = f"{NOSE}:680,360"

COMMANDS = [
    Command("info", ["info", "{mesh}"], {"mesh": "bar.obj"}),
    Command("clean", ["clean", "{mesh}", "{out}", "--handles", "{handles}", "--handles-out", "{hout}"],
            {"mesh": "bumpy.obj", "handles": "bumpy-handles.json"},
            {"out": "clean.obj", "hout": "h.json"},
            {"--merge-tolerance": [*FLOATS[:4], "abc"], "--close-holes": [*COUNTS, "0", "2"],
             "--min-component": [*COUNTS, "0"]}),
    Command("simplify", ["simplify", "{mesh}", "{out}", "--ratio", "0.5"], {"mesh": "bar.obj"},
            {"out": "coarse.obj"},
            {"--ratio": [*FLOATS, "0", "1.5"], "--aggressiveness": FLOATS, "--faces": [*COUNTS, "0"]}),
    Command("deform", ["deform", "{mesh}", "--method", "biharmonic", "--handles", "{handles}",
                       "--out", "{out}", "--info", "{info}"],
            {"mesh": "bar.obj", "handles": "bar-handles.json"}, {"out": "deformed.obj", "info": "info.json"},
            {"--move": ["1=1e300,0,0", "1=nan,0,0", "1=1,2", "x=1,2,3"]}),
    Command("compare", ["compare", "{mesh}", "--handles", "{handles}", "--out", "{out}", "--methods",
                        "biharmonic,laplacian"],
            {"mesh": "plane.obj", "handles": "plane-handles.json"}, {"out": "report/"},
            {"--max-faces": [*COUNTS, "0", "3"], "--move": ["1=1e300,0,0", "1=inf,0,0"]}),
    Command("model-info", ["model-info", "{model}"], {"model": "model.npz"}),
    Command("convert-model", ["convert-model", "{model}", "{out}"], {"model": "model.npz"},
            {"out": "copy.npz"}),
    Command("demo", ["demo", "--out", "{out}", "--steps", "samples", "--offline"], {}, {"out": "demo/"},
            {"--timeout": [*FLOATS, "0", "100000"]}),
    Command("plugins", ["plugins", "--kind", "deformer"], {}, {}, {"--kind": ["deformers", "", "nan"]}),
    Command("fetch-model", ["fetch-model", "sfm", "--url", "{url}", "--dest", "{out}"], {},
            {"out": "models/"},
            {"--url": ["notaurl", "http://127.0.0.1:1/share", "file:///dev/zero", "ftp://127.0.0.1:1/x"]},
            needs_data=True),
    Command("fit", ["fit", "--image", "{image}", "--landmarks", "{pts}", "--out", "{out}"],
            {"image": "image_0010.png", "pts": "image_0010.pts"}, {"out": "fit/"},
            {"--max-iterations": [*COUNTS, "0", "100000"], "--tolerance": [*FLOATS, "0", "2"],
             "--noise": [*FLOATS, "0"]}, needs_data=True),
    Command("fit-multi", ["fit-multi", "--image", "{image}", "--landmarks", "{pts}", "--image", "{image}",
                          "--landmarks", "{pts}", "--out", "{out}"],
            {"image": "image_0010.png", "pts": "image_0010.pts"}, {"out": "multi/"},
            {"--max-iterations": ["0", "1000000000"], "--noise": ["nan", "-1", "0"]}, needs_data=True),
    Command("swap-mouth", ["swap-mouth", "--source", "{image}", "--source-landmarks", "{pts}",
                           "--target", "{image}", "--target-landmarks", "{pts}", "--out", "{out}",
                           "--preview", "{preview}"],
            {"image": "image_0010.png", "pts": "image_0010.pts"}, {"out": "swap.png", "preview": "prev.png"},
            {"--margin": [*FLOATS, "100"]}, needs_data=True),
    Command("edit", ["edit", "--image", "{image}", "--landmarks", "{pts}", "--drag", DRAG,
                     "--out", "{out}", "--preview", "{preview}", "--method", "face-ik"],
            {"image": "image_0010.png", "pts": "image_0010.pts"},
            {"out": "edited.png", "preview": "prev.png"},
            {"--drag": ["100000,380:420,380", f"{NOSE}:5000,380", f"{NOSE}:420,-3000", "nan,1:2,3", "1,2"]},
            needs_data=True),
]

INPUT_KINDS = ("missing", "folder", "dev-zero", "fifo", "oversized", "empty", "garbage", "deep-json")
OUTPUT_KINDS = ("in-the-way", "unknown-extension", "is-an-input", "parent-is-a-file", "no-parent-folder",
                "same-as-other-output")


@dataclass
class Case:
    command: Command
    slot: str
    kind: str
    value: str = ""

    @property
    def id(self) -> str:
        v = f"={self.value}" if self.value else ""
        return f"{self.command.name}-{self.slot}-{self.kind}{v}"


def _cases() -> list[Case]:
    out: list[Case] = []
    for c in COMMANDS:
        for slot, name in c.inputs.items():
            for kind in INPUT_KINDS:
                if kind == "deep-json" and not name.endswith((".json", ".pts")):
                    continue
                out.append(Case(c, slot, kind))
        for slot, name in c.outputs.items():
            for kind in OUTPUT_KINDS:
                if kind == "unknown-extension" and name.endswith("/"):
                    continue
                if kind == "same-as-other-output" and len(c.outputs) < 2:
                    continue
                if kind == "is-an-input" and not c.inputs:
                    continue
                out.append(Case(c, slot, kind))
        for option, values in c.numbers.items():
            out += [Case(c, option, "value", v) for v in values]
    # values that are numbers in files, not options
    clean = next(c for c in COMMANDS if c.name == "deform")
    out.append(Case(clean, "handles", "target-1e300"))
    fit = next(c for c in COMMANDS if c.name == "fit")
    out.append(Case(fit, "pts", "landmarks-of-another-image"))
    return out


CASES = _cases()


# ---- running a case -------------------------------------------------------------------------------
def _snapshot(root: Path) -> dict[str, bytes | None]:
    snap: dict[str, bytes | None] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            rel = os.fspath(p.relative_to(root))
            st = os.lstat(p)
            snap[rel] = p.read_bytes() if stat.S_ISREG(st.st_mode) else None
    return snap


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``(exit status, stdout, stderr)`` of ``igl-face argv`` in this process; a hang raises."""
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(TIMEOUT)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 2
            except _Hang:
                raise
            except BaseException as exc:  # a traceback: the case does not hold
                import traceback

                err.write("Traceback (most recent call last):\n" + "".join(traceback.format_exception(exc)))
                code = -1
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return code, out.getvalue(), err.getvalue()


def _setup(case: Case, inputs: Path, root: Path, monkeypatch) -> list[str]:
    """Prepare the case's folder and return its command line."""
    c = case.command
    inp = root / "in"
    inp.mkdir()
    values: dict[str, str] = {}
    for slot, name in c.inputs.items():
        shutil.copy(inputs / name, inp / name)
        values[slot] = os.fspath(inp / name)
    outdir = root / "out"
    outdir.mkdir()
    for slot, name in c.outputs.items():
        values[slot] = os.fspath(outdir / name.rstrip("/"))
    argv = list(c.argv)
    if case.kind in INPUT_KINDS:
        name = c.inputs[case.slot]
        bad = inp / f"bad-{name}"
        if case.kind == "missing":
            pass
        elif case.kind == "folder":
            bad.mkdir()
        elif case.kind == "dev-zero":
            bad.symlink_to("/dev/zero")
        elif case.kind == "fifo":
            os.mkfifo(bad)
        elif case.kind == "oversized":
            shutil.copy(inputs / name, bad)
            monkeypatch.setenv("IGL_FACE_MAX_INPUT_BYTES", str(max(1, bad.stat().st_size // 2)))
        elif case.kind == "empty":
            bad.write_bytes(b"")
        elif case.kind == "garbage":
            bad.write_bytes(np.random.default_rng(3).integers(0, 256, 3000, dtype=np.uint8).tobytes())
        elif case.kind == "deep-json":
            bad = bad.with_suffix(".json")
            bad.write_text("[" * 100_000 + "]" * 100_000)
        values[case.slot] = os.fspath(bad)
    elif case.kind in OUTPUT_KINDS:
        target = Path(values[case.slot])
        is_folder = c.outputs[case.slot].endswith("/")
        if case.kind == "in-the-way":
            if is_folder:
                target.write_text("a file where the output folder should go\n")
            else:
                target.mkdir()
        elif case.kind == "unknown-extension":
            values[case.slot] = os.fspath(target.with_suffix(".xyz"))
        elif case.kind == "is-an-input":
            values[case.slot] = next(iter(values[s] for s in c.inputs))
        elif case.kind == "parent-is-a-file":
            (outdir / "afile").write_text("x\n")
            values[case.slot] = os.fspath(outdir / "afile" / target.name)
        elif case.kind == "no-parent-folder":
            if is_folder:
                (outdir / "afile").write_text("x\n")  # a folder output's parent chain blocked by a file
                values[case.slot] = os.fspath(outdir / "afile" / "sub" / target.name)
            else:
                values[case.slot] = os.fspath(outdir / "missing" / target.name)
        elif case.kind == "same-as-other-output":
            other = next(s for s in c.outputs if s != case.slot)
            values[case.slot] = values[other]
    elif case.kind == "value":
        option = case.slot
        if option in argv:
            argv[argv.index(option) + 1] = case.value
        else:
            argv += [option, case.value]
    elif case.kind == "target-1e300":
        h = json.loads((inp / c.inputs["handles"]).read_text())
        h["handles"][0]["target"] = [1e300, 0.0, 0.0]
        (inp / c.inputs["handles"]).write_text(json.dumps(h))
    elif case.kind == "landmarks-of-another-image":
        from igl_face.fitting.landmarks import load_landmarks

        L = load_landmarks(inp / "image_0010.pts") * 10.0  # landmarks of a 10x larger photo
        lines = ["version: 1", "n_points: 68", "{", *(f"{x} {y}" for x, y in L), "}"]
        (inp / "image_0010.pts").write_text("\n".join(lines) + "\n")
    values["url"] = URL["sfm"]
    argv = [a.format(**values) for a in argv]
    if "--out" in argv and case.command.name == "demo":
        pass
    return argv


def _hold(case: Case, inputs: Path, root: Path, monkeypatch) -> list[str]:
    """The rules this case breaks (empty: it holds)."""
    argv = _setup(case, inputs, root, monkeypatch)
    before = _snapshot(root)
    clear_model_cache()
    try:
        code, _, err = run_cli(argv)
    except _Hang:
        return [f"hangs (more than {TIMEOUT} s)"]
    after = _snapshot(root)
    broken = []
    if code != 2:
        broken.append(f"exit status {code}, not 2")
    if "Traceback" in err:
        broken.append("a traceback: " + err.strip().splitlines()[-1])
    lines = err.strip().splitlines()
    if len(lines) != 1 or not lines[0].startswith("igl-face: error: "):
        broken.append(f"stderr is not one error line: {err!r}"[:300])
    new = sorted(set(after) - set(before))
    if new:
        broken.append(f"new files: {new}")
    changed = sorted(k for k in before if k in after and after[k] != before[k])
    gone = sorted(set(before) - set(after))
    if changed or gone:
        broken.append(f"inputs changed or removed: {changed + gone}")
    return broken


@pytest.fixture(scope="module")
def sfm_server(tmp_path_factory):
    """A loopback server holding the shared model files (fetch-model's source), when they exist."""
    if not _have_data():
        yield None
        return
    from loopback import serve

    root = tmp_path_factory.mktemp("server")
    shutil.copytree(Path(os.environ["IGL_FACE_DATA"]) / "sfm", root / "share")
    with serve(root) as (url, _):
        URL["sfm"] = url + "/share"
        yield URL["sfm"]
    URL["sfm"] = ""


@pytest.fixture(scope="module")
def base_ok(inputs, sfm_server, tmp_path_factory):
    """Each command's unchanged base case succeeds (so that a hostile case fails for its change)."""
    ok: dict[str, str] = {}
    for c in COMMANDS:
        if c.needs_data and not _have_data():
            continue
        root = tmp_path_factory.mktemp(f"base-{c.name}")
        case = Case(c, "", "base")
        mp = pytest.MonkeyPatch()
        try:
            argv = _setup(case, inputs, root, mp)
            code, _, err = run_cli(argv)
        finally:
            mp.undo()
        ok[c.name] = "" if code == 0 else f"exit {code}: {err.strip()[-300:]}"
    return ok


@pytest.fixture(autouse=True)
def _environment(monkeypatch, tmp_path):
    monkeypatch.setenv("IGL_FACE_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("IGL_FACE_MAX_INPUT_BYTES", raising=False)


def test_every_base_case_succeeds(base_ok):
    assert base_ok and not {k: v for k, v in base_ok.items() if v}


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_input(case, inputs, base_ok, tmp_path, monkeypatch):
    if case.command.needs_data and not _have_data():
        from conftest import data_path

        data_path("sfm/sfm_shape_3448.bin")  # skips with the reason (fails under CI)
    assert not base_ok.get(case.command.name), f"the base case fails: {base_ok[case.command.name]}"
    root = tmp_path / "case"
    root.mkdir()
    broken = _hold(case, inputs, root, monkeypatch)
    assert not broken, "; ".join(broken)


def test_corpus_size():
    """The corpus covers every command and kind (the numbers quoted in the notes come from here)."""
    kinds = {c.kind for c in CASES}
    assert set(INPUT_KINDS) | set(OUTPUT_KINDS) | {"value"} <= kinds
    assert {c.command.name for c in CASES} == {c.name for c in COMMANDS}
    assert len(CASES) >= 300


# ---- targeted cases: each one a bug found by a hostile pass ---------------------------------------
def _one_error(argv: list[str], root: Path) -> str:
    """Run ``argv``; assert the rules (exit 2, one error line, nothing new or changed under ``root``)
    and return the error line."""
    before = _snapshot(root)
    code, _, err = run_cli(argv)
    after = _snapshot(root)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("igl-face: error: "), (code, err)
    assert after == before, sorted(set(after) ^ set(before))
    return lines[0]


@pytest.fixture
def samples(tmp_path) -> Path:
    from igl_face.mesh.samples import write_samples

    d = tmp_path / "in"
    d.mkdir()
    write_samples(d)
    return d


def _suite(folder: Path, extra: str = "", name: str = "bar") -> Path:
    p = folder / "suite.toml"
    p.write_text(f'methods = ["biharmonic"]\n[[case]]\nname = "{name}"\nmesh = "bar.obj"\n'
                 f'handles = "bar-handles.json"\n{extra}')
    return p


@pytest.mark.parametrize("kind", ["escaping-name", "dot-name", "device-mesh", "bad-move", "deep-toml",
                                  "out-is-the-suite-folder", "max-faces"])
def test_compare_suite_refuses_before_any_work(kind, samples, tmp_path):
    """A case named ``../../x`` wrote its report outside --out; a deep TOML file was a
    RecursionError; a device as a mesh, a bad move and a bad --max-faces failed case by case
    (exit 1) after the work, or wrote into the suite's own folder."""
    out = tmp_path / "out"
    argv_extra: list[str] = []
    if kind == "escaping-name":
        suite = _suite(samples, name="../../escaped")
    elif kind == "dot-name":
        suite = _suite(samples, name="..")
    elif kind == "device-mesh":
        suite = _suite(samples)
        suite.write_text(suite.read_text().replace('"bar.obj"', '"/dev/zero"'))
    elif kind == "bad-move":
        suite = _suite(samples, 'move = ["1=nan,0,0"]\n')
    elif kind == "deep-toml":
        suite = samples / "suite.toml"
        suite.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    elif kind == "out-is-the-suite-folder":
        suite = _suite(samples)
        out = samples
    else:
        suite = _suite(samples)
        argv_extra = ["--max-faces", "-1"]
    argv = ["compare-suite", str(suite), "--out", str(out), "--workers", "1", *argv_extra]
    line = _one_error(argv, tmp_path)
    assert {"escaping-name": "plain file name", "dot-name": "plain file name", "device-mesh": "device",
            "bad-move": "--move", "deep-toml": "nested too deeply",
            "out-is-the-suite-folder": "holds the input", "max-faces": "--max-faces"}[kind] in line


def test_a_json_integer_of_thousands_of_digits_is_one_error(samples, tmp_path):
    """Python refuses to convert an integer of more than 4300 digits: a ValueError traceback."""
    h = samples / "bar-handles.json"
    h.write_text(h.read_text().replace('"vertex": 0', '"vertex": ' + "9" * 5000, 1))
    line = _one_error(["deform", str(samples / "bar.obj"), "--method", "biharmonic", "--handles", str(h),
                       "--out", str(tmp_path / "d.obj")], tmp_path)
    assert "bar-handles.json: not valid JSON" in line


@pytest.mark.parametrize("name", ["bar.obj", "bar-handles.json"])
def test_a_sparse_file_is_refused_unread(name, samples, tmp_path):
    """``truncate -s 2G`` (under the 4 GiB input limit) was read whole: 11-45 s and 2-4 GB of memory."""
    import time

    big = samples / name
    big.unlink()
    with open(big, "wb") as fh:
        fh.truncate(2 << 30)
    t = time.perf_counter()
    line = _one_error(["deform", str(samples / "bar.obj"), "--method", "biharmonic", "--handles",
                       str(samples / "bar-handles.json"), "--out", str(tmp_path / "d.obj")], tmp_path)
    assert time.perf_counter() - t < 20  # generous: reading it took 11 s or more, refusing takes ms
    assert name in line and ("all zero" in line or "limit for a document" in line)


def test_compare_refuses_an_out_folder_holding_its_inputs(samples, tmp_path):
    line = _one_error(["compare", str(samples / "plane.obj"), "--handles",
                       str(samples / "plane-handles.json"), "--out", str(samples), "--methods", "biharmonic"],
                      tmp_path)
    assert "holds the input" in line


def _batch_manifest(folder: Path, text: str) -> Path:
    p = folder / "manifest.csv"
    p.write_text(text)
    return p


@pytest.mark.parametrize("kind", ["list", "deep"])
def test_fit_batch_refuses_a_broken_run_manifest(kind, inputs, tmp_path):
    """A ``_run.json`` that is a JSON list was an AttributeError, a deep one a RecursionError."""
    out = tmp_path / "results"
    out.mkdir()
    (out / "_run.json").write_text("[]" if kind == "list" else "[" * 100_000 + "]" * 100_000)
    m = _batch_manifest(tmp_path, "id,landmarks,width,height\na,x.pts,100,100\n")
    line = _one_error(["fit-batch", str(m), "--out", str(out), "--model", str(inputs / "model.npz"),
                       "--workers", "1", "--quiet"], tmp_path)
    assert "_run.json" in line


def test_fit_batch_with_an_unreadable_manifest_leaves_no_results_folder(inputs, tmp_path):
    """The results folder and its ``_run.json`` were created before the manifest's first rows were
    read: a CSV error left a results folder behind. Meanwhile port 8787 is taken (another Dask
    cluster's dashboard): that was a UserWarning on stderr."""
    import socket

    m = _batch_manifest(tmp_path, 'id,landmarks,image\n"a,x.pts\n')
    held = socket.socket()
    try:
        with contextlib.suppress(OSError):  # taken already: just as good
            held.bind(("127.0.0.1", 8787))
            held.listen()
        line = _one_error(["fit-batch", str(m), "--out", str(tmp_path / "results"), "--model",
                           str(inputs / "model.npz"), "--workers", "1", "--quiet"], tmp_path)
    finally:
        held.close()
    assert "manifest.csv: cannot read the manifest" in line


def test_batch_report_worst_must_not_be_negative(tmp_path):
    line = _one_error(["batch-report", str(tmp_path), "--out", str(tmp_path / "r"), "--worst", "-1"],
                      tmp_path)
    assert "--worst" in line


def _png_header(w: int, h: int, body: bytes = b"") -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(body))
            + chunk(b"IEND", b""))


def test_an_image_of_too_many_pixels_is_refused_by_its_header(tmp_path, capfd):
    """A 74-byte PNG declaring 30000x30000 pixels: refused before decoding (an 840 KB PNG of
    17000x17000 decoded to 1.8 GB); the C library's own stderr message is no second line."""
    from igl_face.errors import ImageError
    from igl_face.image import read_image

    p = tmp_path / "huge.png"
    p.write_bytes(_png_header(30000, 30000, b"\0" * 1000))
    with pytest.raises(ImageError, match=r"30000x30000 pixels is more than the limit"):
        read_image(p)
    small = tmp_path / "short.png"  # within the limit, but its data ends early: libpng complains
    small.write_bytes(_png_header(2000, 2000, b"\0" * 1000))
    with pytest.raises(ImageError, match="not a readable image") as e:
        read_image(small)
    assert "libpng" in str(e.value)  # its reason, in our one line
    assert capfd.readouterr().err == ""


def test_the_pixel_limit_is_configurable(tmp_path, monkeypatch):
    import cv2

    from igl_face.errors import ImageError
    from igl_face.image import read_image

    p = tmp_path / "a.png"
    cv2.imwrite(str(p), np.zeros((40, 50, 3), np.uint8))
    assert read_image(p).shape == (40, 50, 3)
    monkeypatch.setenv("IGL_FACE_MAX_IMAGE_PIXELS", "1000")
    with pytest.raises(ImageError, match=r"50x40 pixels is more than the limit of 1000"):
        read_image(p)
    monkeypatch.setenv("IGL_FACE_MAX_IMAGE_PIXELS", "many")
    with pytest.raises(IglFaceError, match="IGL_FACE_MAX_IMAGE_PIXELS"):
        read_image(p)





def test_ctrl_c_while_importing_is_one_line(monkeypatch, capsys):
    """Ctrl-C in the first second (the commands' modules being imported) was a traceback; inside
    an import it can even come out as a RuntimeError whose context is the KeyboardInterrupt."""
    import igl_face.cli as cli

    def interrupted(*a, **k):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise RuntimeError("Error calling __set_name__") from exc

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["info", "x.obj"]) == 130
    assert capsys.readouterr().err == "igl-face: interrupted\n"
    monkeypatch.setattr(cli, "build_parser", lambda: (_ for _ in ()).throw(KeyboardInterrupt()))
    assert cli.main(["info", "x.obj"]) == 130


def test_fit_compare_repeats_are_bounded(tmp_path):
    """``--repeats 1000000000`` ran (timed fits) for ever."""
    from igl_face.fitting.stage_compare import compare_stages

    line = _one_error(["fit-compare", "--image", "x.png", "--landmarks", "x.pts", "--vary",
                       "contour=model-contour", "--repeats", "1000000000", "--out", str(tmp_path / "fc")],
                      tmp_path)
    assert "--repeats" in line
    with pytest.raises(IglFaceError, match=r"repeats must be an integer in \[1, 1000\]"):
        compare_stages([object()], {"contour": ["model-contour"]}, repeats=10**9)


def test_fit_batch_folder_of_hostile_files_given_by_a_relative_path(inputs, tmp_path, monkeypatch):
    """A relative INPUT folder was a ValueError traceback (relative_to an absolute root); a FIFO or
    a link to /dev/zero named NAME.pts hung the workers' fast .pts reader, a FIFO photo beside a
    .pts hung the image-header reader. Each is now its face's read-error row."""
    import pyarrow.parquet as pq

    from igl_face.fitting.landmarks import save_landmarks

    data = tmp_path / "faces"
    data.mkdir()
    k = np.arange(68)
    save_landmarks(data / "good.pts", np.column_stack([320 + 100 * np.cos(k), 240 + 90 * np.sin(1.3 * k)]))
    (data / "good.ppm").write_bytes(b"P6\n640 480\n255\n" + b"\0" * (640 * 480 * 3))
    os.mkfifo(data / "fifo.pts")
    (data / "zero.pts").symlink_to("/dev/zero")
    shutil.copy(data / "good.pts", data / "pipe-photo.pts")
    os.mkfifo(data / "pipe-photo.png")
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(["fit-batch", "faces", "--out", "results", "--model", str(inputs / "model.npz"),
                            "--workers", "1", "--quiet"])
    assert code == 0, err
    t = pq.read_table(tmp_path / "results").to_pydict()
    status = dict(zip(t["id"], t["status"], strict=True))
    assert status.pop("good") != "read-error"
    assert status == {"fifo": "read-error", "zero": "read-error", "pipe-photo": "read-error"}
