"""The results folder of a batch: Parquet part files written atomically and the run's manifest.

``RESULTS/_run.json`` records what the run is (the input's fingerprint, the chunk size, the model,
the stages and their parameters); ``RESULTS/part-NNNNNN.parquet`` holds chunk ``NNNNNN``'s rows.
A part is written to a temporary name and renamed, so it is either complete or absent: rerunning
the same command after a crash (or ``kill -9``) skips the chunks whose part exists and fits the
others, giving exactly one row per input. A rerun with another model, other stages or parameters,
another chunk size or a changed input is refused: its rows would not belong to the same table.
When every chunk is written, ``_run.json`` records ``complete: true`` and the row count.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from igl_face.errors import IglFaceError
from igl_face.files import atomic_path, check_writable_folder, load_json, read_input, write_text

RUN_FILE = "_run.json"
FORMAT = "igl-face-batch/1"
_PART = re.compile(r"^part-(\d{6})\.parquet$")


class ResultsFolder:
    """The output dataset of one run (created, or checked for a resume)."""

    def __init__(self, path: str | os.PathLike[str], run: dict[str, Any]) -> None:
        self.path = Path(path)
        self.run = {"format": FORMAT, **run}
        p = self.path
        if p.exists() and not p.is_dir():
            raise IglFaceError(f"--out {os.fspath(p)!r} exists and is not a folder")
        manifest = p / RUN_FILE
        self._pending = False
        if manifest.exists():
            old = load_json(read_input(manifest, document=True),
                            f"{manifest}: unreadable run manifest (use a new --out)")
            if not isinstance(old, dict):
                raise IglFaceError(f"{manifest}: not a run manifest (a JSON object expected); "
                                   "use a new --out")
            old_run = {k: v for k, v in old.items()
                       if k not in ("complete", "rows", "chunks", "last_invocation")}
            if old_run != self.run:
                keys = sorted(k for k in set(old_run) | set(self.run) if old_run.get(k) != self.run.get(k))
                raise IglFaceError(
                    f"{os.fspath(p)}: holds the results of a different run ({', '.join(keys)} differ); "
                    "rerun with the same options to resume, or choose a new --out")
            self.resumed = True
        else:
            if p.exists() and any(p.iterdir()):
                raise IglFaceError(f"--out {os.fspath(p)!r} is a non-empty folder that is not a batch's "
                                   "results; refusing to write into it")
            check_writable_folder(p, f"--out {os.fspath(p)!r}")
            self._pending = True  # created with the first part: a run that fails before has no output
            self.resumed = False
        if p.is_dir():
            for f in p.iterdir():  # temporary files of parts a killed run did not finish
                if f.name.startswith(".part-"):
                    f.unlink(missing_ok=True)

    def _create(self) -> None:
        """Create the folder and its manifest (once, before the first file is written)."""
        if self._pending:
            self.path.mkdir(parents=True, exist_ok=True)
            run = {**self.run, "complete": False}
            write_text(self.path / RUN_FILE, json.dumps(run, indent=1, sort_keys=True))
            self._pending = False

    def done(self) -> set[int]:
        """Indices of the chunks whose part file is complete."""
        if not self.path.is_dir():
            return set()
        return {int(m.group(1)) for f in self.path.iterdir() if (m := _PART.match(f.name))}

    def part_path(self, index: int) -> Path:
        return self.path / f"part-{index:06d}.parquet"

    def write_part(self, index: int, table: Any) -> None:
        """Write chunk ``index``'s rows atomically."""
        import pyarrow.parquet as pq

        self._create()
        try:
            with atomic_path(self.part_path(index)) as tmp:
                pq.write_table(table, tmp, compression="zstd")
        except OSError as exc:
            raise IglFaceError(f"cannot write {self.part_path(index)}: {exc.strerror or exc}") from None

    def finish(self, rows: int, chunks: int, summary: dict[str, Any] | None = None) -> None:
        """Record the run as complete (``summary``: what this last invocation measured)."""
        self._create()
        d = {**self.run, "complete": True, "rows": rows, "chunks": chunks}
        if summary is not None:
            d["last_invocation"] = summary
        write_text(self.path / RUN_FILE, json.dumps(d, indent=1, sort_keys=True, default=float))


def read_results(path: str | os.PathLike[str], columns: list[str] | None = None) -> Any:
    """The results dataset at ``path`` as one ``pyarrow.Table`` (``columns`` to read fewer)."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    p = Path(path)
    if not (p / RUN_FILE).exists():
        raise IglFaceError(f"{os.fspath(p)}: not a batch results folder (no {RUN_FILE})")
    parts = sorted(f for f in p.iterdir() if _PART.match(f.name))
    if not parts:
        raise IglFaceError(f"{os.fspath(p)}: no results yet (no part files)")
    try:
        return ds.dataset([os.fspath(f) for f in parts], format="parquet").to_table(columns=columns)
    except (OSError, pa.ArrowException) as exc:
        raise IglFaceError(f"{os.fspath(p)}: cannot read the results: {str(exc).splitlines()[0]}") from None
