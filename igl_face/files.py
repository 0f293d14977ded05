"""Files in and out: checked whole-file reads with one clear error, atomic and staged writes.

Inputs are read in one call that turns any OS error into the caller's ``IglFaceError`` subclass,
naming the file. An input must be a regular file (a symlink to one is fine; ``/dev/zero``, a FIFO,
a socket or a folder are refused before any read) no larger than ``max_input_bytes()`` (4 GiB by
default; ``IGL_FACE_MAX_INPUT_BYTES`` sets it, e.g. ``IGL_FACE_MAX_INPUT_BYTES=100M``), so that a
mistaken path fails at once instead of reading forever. ``load_json`` parses JSON with the same
care (and ``load_toml`` TOML): a document nested too deeply is an error, not a ``RecursionError``.

Outputs are written to a temporary file in the same folder, then ``os.replace``d: a crash or an
error half-way leaves no half-written output, and an output path that names one of the command's
inputs is refused before anything is written. A command that writes several files stages them
all (``StagedOutputs``) and moves them in only when every one is written: all or none. Every
temporary is hidden and named ``.igl-face-tmp-<pid>-...``; ``install_signal_handlers`` turns
SIGTERM into the same clean unwinding as Ctrl-C, and temporaries left by a killed process (whose
pid is gone) are removed by the next run that stages into the same folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from igl_face.errors import IglFaceError

ENV_MAX_INPUT = "IGL_FACE_MAX_INPUT_BYTES"
DEFAULT_MAX_INPUT = 4 << 30
"""Inputs larger than this (4 GiB) are refused unless ``IGL_FACE_MAX_INPUT_BYTES`` allows them."""

TMP_PREFIX = ".igl-face-tmp-"
"""Every temporary file or folder igl-face creates starts with this (hidden) prefix."""

_SIZE = re.compile(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([kmgt]?)i?b?\s*\Z", re.IGNORECASE)


def display_path(path: str | os.PathLike[str] | bytes) -> str:
    """``path`` as printable text: a file name that is not valid UTF-8 shows its bytes escaped."""
    p = os.fsdecode(path) if isinstance(path, bytes) else os.fspath(path)
    return p.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def parse_size(text: str) -> int:
    """``"4G"`` -> 4 GiB, ``"100M"``, ``"512k"``, ``"12345"`` (bytes); ``ValueError`` otherwise."""
    m = _SIZE.match(text)
    if not m:
        raise ValueError(f"not a size: {text!r} (e.g. 4G, 100M, 12345)")
    value = float(m.group(1)) * 1024 ** " kmgt".index(m.group(2).lower() or " ")
    if value < 1:
        raise ValueError(f"size must be at least 1 byte: {text!r}")
    return int(value)


def max_input_bytes(document: bool = False) -> int:
    """The largest input file accepted: ``IGL_FACE_MAX_INPUT_BYTES`` (e.g. ``100M``), else 4 GiB,
    or for a ``document`` (landmarks, handles, a JSON or TOML file: text read whole) 256 MiB."""
    env = os.environ.get(ENV_MAX_INPUT)
    if not env:
        return DEFAULT_MAX_DOCUMENT if document else DEFAULT_MAX_INPUT
    try:
        return parse_size(env)
    except ValueError as exc:
        raise IglFaceError(f"{ENV_MAX_INPUT}: {exc}") from None


DEFAULT_MAX_DOCUMENT = 256 << 20
"""Text documents (landmarks, handles, JSON, TOML) larger than this (256 MiB) are refused unless
``IGL_FACE_MAX_INPUT_BYTES`` is set."""

BLANK_PROBE = 1 << 16
"""A file larger than this whose first ``BLANK_PROBE`` bytes are all zero is refused unread."""

ENV_MAX_PIXELS = "IGL_FACE_MAX_IMAGE_PIXELS"
DEFAULT_MAX_PIXELS = 1 << 28
"""Images of more pixels than this (268 million, 16384 x 16384) are refused unless
``IGL_FACE_MAX_IMAGE_PIXELS`` allows them: a small compressed file can decode to gigabytes."""


def max_image_pixels() -> int:
    """The most pixels an input image may have: ``IGL_FACE_MAX_IMAGE_PIXELS`` (a count such as
    ``400M``, suffixes as ``parse_size``), else 2**28."""
    env = os.environ.get(ENV_MAX_PIXELS)
    if not env:
        return DEFAULT_MAX_PIXELS
    try:
        return parse_size(env)
    except ValueError as exc:
        raise IglFaceError(f"{ENV_MAX_PIXELS}: {exc}") from None


def check_input_file(path: str | os.PathLike[str], error: type[IglFaceError] = IglFaceError, *,
                     document: bool = False) -> int:
    """Raise ``error`` unless ``path`` is a readable regular file within the size limit
    (``max_input_bytes(document)``); its size.

    Symlinks are followed. Devices (``/dev/zero``), FIFOs, sockets and folders are refused
    without opening them, so that a mistaken path never blocks or reads without end. A file whose
    first 64 KiB are all zero bytes (a sparse file made by ``truncate -s 2G``, a blank disk image)
    is no format igl-face reads; it is refused after reading those bytes only.
    """
    if path is None or not isinstance(path, (str, os.PathLike)):
        raise error(f"expected a file path, got {type(path).__name__}")
    p = display_path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{p}: cannot read: no such file") from None
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{p}: cannot read: it is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise error(f"{p}: cannot read: it is {kind}, not a regular file")
    limit = max_input_bytes(document)
    if st.st_size > limit:
        small = document and not os.environ.get(ENV_MAX_INPUT)
        what = "the limit for a document" if small else "the input limit"
        raise error(f"{p}: {st.st_size} bytes is larger than {what} of {limit} bytes "
                    f"(set {ENV_MAX_INPUT} to allow more)")
    if st.st_size > BLANK_PROBE:
        try:
            with open(path, "rb") as fh:
                head = fh.read(BLANK_PROBE)
        except OSError as exc:
            raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
        if len(head) == BLANK_PROBE and not head.strip(b"\0"):
            raise error(f"{p}: its first {BLANK_PROBE} bytes are all zero ({st.st_size} bytes in all: a "
                        "sparse or blank file), not a file igl-face reads")
    return int(st.st_size)


def read_input(path: str | os.PathLike[str], error: type[IglFaceError] = IglFaceError, *,
               document: bool = False) -> bytes:
    """The bytes of the file at ``path``; a missing, unreadable, irregular or oversized file raises
    ``error`` naming it (see ``check_input_file``; ``document``: the smaller limit of text read whole)."""
    size = check_input_file(path, error, document=document)
    p = display_path(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(size + 1)
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    except MemoryError:
        raise error(f"{p}: not enough memory to read {size} bytes") from None
    if len(data) > size and len(data) > max_input_bytes(document):
        raise error(f"{p}: grew beyond the input limit while being read")
    return data


def load_json(text: str | bytes, source: str, error: type[IglFaceError] = IglFaceError, **kw: Any) -> Any:
    """``json.loads(text)``; malformed or too deeply nested JSON, or an integer longer than Python
    converts (``sys.get_int_max_str_digits``), raises ``error`` naming ``source``."""
    try:
        return json.loads(text, **kw)
    except RecursionError:
        raise error(f"{source}: JSON nested too deeply") from None
    except json.JSONDecodeError as exc:
        raise error(f"{source}: not valid JSON: {exc}") from None
    except ValueError as exc:  # an integer of thousands of digits, a decoding error
        raise error(f"{source}: not valid JSON: {exc}") from None


def load_toml(text: str | bytes, source: str, error: type[IglFaceError] = IglFaceError, *,
              what: str = "TOML") -> dict[str, Any]:
    """``tomllib.loads(text)``; text that is not UTF-8, malformed or too deeply nested TOML raises
    ``error``: "``source``: not ``what``: the reason"."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        s = text.decode("utf-8") if isinstance(text, bytes) else text
        return tomllib.loads(s)
    except RecursionError:
        raise error(f"{source}: not {what}: nested too deeply") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError) as exc:
        raise error(f"{source}: not {what}: {exc}") from None


def read_document(path: str | os.PathLike[str], fmt: str, versions: tuple[int, ...], what: str,
                  error: type[IglFaceError] = IglFaceError) -> dict[str, Any]:
    """A JSON file igl-face wrote: an object whose ``format`` is ``fmt`` and ``version`` one of
    ``versions``; anything else raises ``error`` naming the file (``what``: "a fit file", ...)."""
    p = os.fspath(path)
    doc = load_json(read_input(p, error, document=True), p, error)
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        raise error(f"{p}: not {what} (format {fmt!r} expected)")
    if doc.get("version") not in versions:
        raise error(f"{p}: {what} of version {doc.get('version')!r} is not supported (this igl-face reads "
                    f"version {', '.join(map(str, versions))})")
    return doc


def refuse_overwrite(out: str | os.PathLike[str], *inputs: str | os.PathLike[str] | None) -> None:
    """Raise ``IglFaceError`` if ``out`` is the same file as any of ``inputs``."""
    o = Path(out).expanduser().resolve()
    for i in inputs:
        if i is None:
            continue
        p = Path(i).expanduser().resolve()
        if o == p or (o.exists() and p.exists() and os.path.samefile(o, p)):
            raise IglFaceError(f"output {os.fspath(out)!r} is an input; refusing to overwrite it")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary name keeps ``path``'s suffix, so writers that choose a format by extension work.
    """
    target = Path(path).expanduser()
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise IglFaceError(f"cannot write {os.fspath(path)!r}: folder {os.fspath(parent)!r} does not exist")
    _sweep_once(parent)  # a killed run's leftovers go before they can be mistaken
    try:
        fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{os.getpid()}-{target.name}.", suffix=target.suffix,
                                   dir=parent)
    except OSError as exc:
        raise IglFaceError(f"{display_path(path)}: cannot write: {exc.strerror or exc}") from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    tmp_path = Path(tmp)
    try:
        try:
            yield tmp_path
        except OSError as exc:  # the writer failed: disk full, an I/O error, a format refused
            raise IglFaceError(f"{display_path(path)}: cannot write: {exc.strerror or exc}") from None
        try:
            os.replace(tmp_path, target)
        except OSError as exc:
            raise IglFaceError(f"{display_path(path)}: cannot write: {exc.strerror or exc}") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise IglFaceError(f"{display_path(path)}: cannot write: {exc.strerror or exc}") from None


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


# ---- checking outputs before any work --------------------------------------------------------
def check_outputs(outputs: Sequence[str | os.PathLike[str]],
                  inputs: Sequence[str | os.PathLike[str] | None] = (), *,
                  extensions: dict[str | None, Sequence[str]] | None = None,
                  create_folders: bool = False) -> None:
    """Raise ``IglFaceError`` for outputs that cannot be written, before any work starts.

    Refused: two outputs naming the same file, an output that is an input, an output that is an
    existing folder, an output whose folder is missing (unless ``create_folders``: the command
    creates its output folder) or not writable, and (with ``extensions``, ``{output: allowed
    suffixes}``) an output with an extension its writer does not know.
    """
    seen: dict[Path, str] = {}
    for out in outputs:
        label = display_path(out)
        target = Path(out).expanduser()
        key = target.resolve()
        if key in seen:
            raise IglFaceError(f"{label}: the same file is given for two outputs ({seen[key]} and {label})")
        seen[key] = label
        refuse_overwrite(out, *inputs)
        if target.is_dir():
            raise IglFaceError(f"{label}: cannot write: a folder is in the way")
        allowed = (extensions or {}).get(os.fspath(out))
        if allowed is not None and target.suffix.lower() not in allowed:
            raise IglFaceError(f"{label}: unknown output extension {target.suffix or '(none)'!r}; "
                               f"use {', '.join(allowed)}")
        parent = target.parent if str(target.parent) else Path(".")
        if not create_folders and not parent.is_dir():
            raise IglFaceError(f"{label}: cannot write: folder {display_path(parent)} does not exist")
        check_writable_folder(parent, label)


def check_output_folder(folder: str | os.PathLike[str], inputs: Sequence[str | os.PathLike[str] | None],
                        label: str | None = None) -> None:
    """Raise ``IglFaceError`` if the output folder ``folder`` is one of ``inputs`` (an input folder)
    or the folder holding one of them: a command's report files must not land among its inputs,
    where they could replace one or be taken for one (symlinks are followed)."""
    who = label or display_path(folder)
    o = Path(folder).expanduser().resolve()
    for i in inputs:
        if i is None:
            continue
        p = Path(i).expanduser().resolve()
        if o == p or (o.is_dir() and p.exists() and os.path.samefile(o, p)):
            raise IglFaceError(f"{who}: is an input; choose another output folder")
        if o == p.parent:
            raise IglFaceError(f"{who}: holds the input {display_path(i)}; choose another output folder "
                               "(outputs are never written among the inputs)")


def check_writable_folder(folder: str | os.PathLike[str], label: str | None = None) -> None:
    """Raise ``IglFaceError`` unless ``folder`` (or, if missing, its nearest existing ancestor, in
    which it would be created) is a writable folder."""
    f = Path(folder).expanduser()
    probe = f
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    who = label or display_path(folder)
    if probe.exists() and not probe.is_dir():
        raise IglFaceError(f"{who}: cannot write: {display_path(probe)} is a file, not a folder")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise IglFaceError(f"{who}: cannot write: no permission to write in {display_path(probe)}")


IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
"""Photo outputs igl-face writes (through OpenCV)."""

MESH_EXTENSIONS = (".obj", ".off", ".ply", ".stl")
"""Mesh outputs igl-face writes."""


# ---- staged multi-file outputs -----------------------------------------------------------------
class StagedOutputs:
    """Write several output files all or none.

    ::

        with StagedOutputs(out_dir) as stage:
            save_mesh(mesh, stage.path("mesh.obj"))
            write_text(stage.path("fit.json"), text)
        # here every file is in out_dir; after an exception (or SIGTERM, SIGINT) none is, and
        # out_dir was not created if it did not exist

    Files are written into a hidden staging folder beside ``folder`` (``.igl-face-tmp-<pid>-...``)
    and moved in by ``os.replace`` once the block succeeds, holding an exclusive lock on ``folder``
    so that two runs finishing at once do not interleave their files. ``owns`` names the glob
    patterns of files the command writes a varying number of (``"mesh_*.obj"``): files matching
    them that this run does not write are an earlier run's and are removed, so two runs into one
    folder never mix their outputs (other files are never touched). ``folder=None`` stages files
    named by full path (``stage.path_for(target)``) beside their targets.
    """

    def __init__(self, folder: str | os.PathLike[str] | None = None, *, owns: Sequence[str] = ()) -> None:
        self.folder = Path(folder).expanduser() if folder is not None else None
        self.owns = tuple(owns)
        self._staged: dict[Path, Path] = {}
        self._dirs: list[Path] = []
        self.written: list[Path] = []

    def __enter__(self) -> StagedOutputs:
        if self.folder is not None:
            check_writable_folder(self.folder)
            if self.folder.exists() and not self.folder.is_dir():
                raise IglFaceError(f"{display_path(self.folder)}: cannot write: a file is in the way")
        return self

    def _stage_dir(self, parent: Path) -> Path:
        for d in self._dirs:
            if d.parent == parent:
                return d
        remove_stale_temporaries(parent)
        try:
            d = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{os.getpid()}-", dir=parent))
        except OSError as exc:
            raise IglFaceError(f"{display_path(parent)}: cannot write: {exc.strerror or exc}") from None
        self._dirs.append(d)
        return d

    def path(self, name: str) -> Path:
        """A staging path for the output ``folder/name``."""
        if self.folder is None:
            raise IglFaceError("StagedOutputs(None): use path_for(target)")
        return self.path_for(self.folder / name)

    def dir(self) -> Path:
        """The staging folder standing for ``folder``: every file written into it (under its final
        name, siblings a writer adds included, e.g. an OBJ's ``.mtl``) is moved into ``folder``."""
        if self.folder is None:
            raise IglFaceError("StagedOutputs(None) has no output folder")
        anchor = self.folder.parent if str(self.folder.parent) else Path(".")
        while not anchor.is_dir() and anchor.parent != anchor:
            anchor = anchor.parent
        if getattr(self, "_folder_stage", None) is None:
            self._folder_stage = self._stage_dir(anchor) / "out"
            self._folder_stage.mkdir()
        return self._folder_stage

    def path_for(self, target: str | os.PathLike[str]) -> Path:
        """A staging path for the output file ``target`` (anywhere)."""
        t = Path(target).expanduser()
        if t in self._staged:
            return self._staged[t]
        anchor = t.parent if str(t.parent) else Path(".")
        if self.folder is not None and anchor == self.folder:
            anchor = self.folder.parent if str(self.folder.parent) else Path(".")
        while not anchor.is_dir() and anchor.parent != anchor:  # stage in the nearest existing folder
            anchor = anchor.parent
        d = self._stage_dir(anchor)
        staged = d / f"{len(self._staged)}-{t.name}"
        self._staged[t] = staged
        return staged

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        try:
            if exc_type is None:
                self._commit()
        finally:
            for d in self._dirs:
                shutil.rmtree(d, ignore_errors=True)

    def _commit(self) -> None:
        missing = [t for t, s in self._staged.items() if not s.exists()]
        if missing:
            raise IglFaceError(f"{display_path(missing[0])}: was not written")
        fs = getattr(self, "_folder_stage", None)
        if fs is not None and self.folder is not None:
            for f in sorted(fs.iterdir()):
                self._staged.setdefault(self.folder / f.name, f)
        try:
            if self.folder is not None:
                self.folder.mkdir(parents=True, exist_ok=True)
            with _folder_lock(self.folder):
                for target, staged in self._staged.items():
                    if target.is_dir():
                        raise IglFaceError(f"{display_path(target)}: cannot write: a folder is in the way")
                    os.replace(staged, target)
                    self.written.append(target)
                if self.folder is not None:
                    ours = {t.resolve() for t in self._staged}
                    for pattern in self.owns:
                        for old in self.folder.glob(pattern):
                            if old.resolve() not in ours and old.is_file():
                                old.unlink()
        except OSError as exc:
            raise IglFaceError(f"{display_path(exc.filename or self.folder or '.')}: cannot write: "
                               f"{exc.strerror or exc}") from None


@contextlib.contextmanager
def _folder_lock(folder: Path | None) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder`` (nothing where folders cannot be locked)."""
    if folder is None:
        yield
        return
    try:
        import fcntl

        fd = os.open(folder, os.O_RDONLY)
    except (ImportError, OSError):
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def is_temporary(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names one of igl-face's temporaries (never an output)."""
    return Path(path).name.startswith(TMP_PREFIX)


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries in ``folder`` left by igl-face processes that no longer run."""
    removed: list[Path] = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for e in entries:
        m = re.match(re.escape(TMP_PREFIX) + r"(\d+)-", e.name)
        if not m or _pid_alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            shutil.rmtree(e) if e.is_dir() and not e.is_symlink() else e.unlink()
            removed.append(e)
    return removed


_SWEPT: set[str] = set()


def _sweep_once(folder: Path) -> None:
    """``remove_stale_temporaries(folder)`` the first time this process writes there: a sweep
    lists the whole folder, so one per write would make writing N files into it O(N^2)."""
    try:
        key = os.fspath(folder.resolve())
    except OSError:
        key = os.fspath(folder)
    if key not in _SWEPT:
        remove_stale_temporaries(folder)
        _SWEPT.add(key)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM, so that ``finally`` blocks remove temporaries."""


def install_signal_handlers() -> None:
    """Make SIGTERM (and SIGHUP) unwind like Ctrl-C: ``Terminated`` is raised in the main thread."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def _raise(signum: int, frame: object) -> None:
        raise Terminated(signum)

    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) in (signal.SIG_DFL, None):
            signal.signal(sig, _raise)
