"""The inputs of a batch: a folder of landmark files or a manifest (CSV or Parquet), read in chunks.

A *folder*: every ``.pts``/``.ljson`` file under it (sorted, hidden entries skipped), each with its
photo beside it (same name, an image extension) for the image size; the id is the landmark
file's path relative to the folder, without the extension, and the subject its folder. Every photo
without a landmark file of its name beside it is a row too, with no landmark file: the worker
detects its landmarks (``igl_face.batch.detect``); its id is its path without the extension (with
it, when photos of one name have several extensions).

A *manifest*: one row per face with columns ``id, landmarks, image`` or ``id, landmarks, width,
height`` (``image`` may be given too), and optionally ``subject``. Relative paths are relative to
the manifest's folder. A manifest of millions of rows is streamed (``pyarrow.csv.open_csv``,
``ParquetFile.iter_batches``): only one chunk of rows is in memory at a time.

``InputSource.chunks(n, group_by_subject)`` cuts the rows into consecutive chunks of ``n``
(extended to the end of a subject's rows when grouping, which needs each subject's rows to be
consecutive); the chunking depends only on the input and ``n``, so a rerun finds the same chunks.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from igl_face.batch.headers import IMAGE_EXTENSIONS
from igl_face.errors import IglFaceError

LANDMARK_EXTENSIONS = (".pts", ".ljson")
COLUMNS = ("id", "landmarks", "image", "width", "height", "subject")

Rows = dict[str, list[Any]]
"""A chunk of input rows, column-wise: ``COLUMNS`` -> one value per row (None where not given)."""


def needs_detection(rows: Rows) -> list[bool]:
    """Per row: it has a photo but no landmark file, so its landmarks are to be detected."""
    return [lm is None and img is not None for lm, img in zip(rows["landmarks"], rows["image"], strict=True)]


class InputSource:
    """A batch input (folder, CSV or Parquet manifest), validated when opened.

    Attributes
    ----------
    path : the input as given; kind : ``"folder"``, ``"csv"`` or ``"parquet"``
    total : the number of rows (None if unknown before reading)
    fingerprint : what identifies the input for a resume (path, size and modification time)
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        p = Path(path)
        self.path = os.fspath(path)
        if not p.exists():
            raise IglFaceError(f"{self.path}: input not found (a folder of landmark files and photos, "
                               "or a manifest)")
        self.root = p.resolve() if p.is_dir() else p.resolve().parent
        if p.is_dir():
            self.kind = "folder"
            self._files = _folder_entries(p)
            self.total: int | None = len(self._files)
            self.detect = sum(1 for _, lm, _ in self._files if lm is None)
            self.fingerprint = {"kind": "folder", "path": os.fspath(p.resolve()), "files": self.total}
            return
        self.detect = None  # not known before reading: manifest rows without landmarks are detected
        ext = p.suffix.lower()
        if ext in (".csv", ".txt", ".tsv"):
            self.kind = "csv"
        elif ext in (".parquet", ".pq"):
            self.kind = "parquet"
        else:
            raise IglFaceError(f"{self.path}: unknown input type {ext or '(none)'!r}; give a folder, "
                               "a .csv or a .parquet manifest")
        st = p.stat()
        self.fingerprint = {"kind": self.kind, "path": os.fspath(p.resolve()), "size": st.st_size,
                            "mtime_ns": st.st_mtime_ns}
        self.columns = self._manifest_columns()
        missing = [c for c in ("id", "landmarks") if c not in self.columns]
        if not missing and "image" not in self.columns and not {"width", "height"} <= set(self.columns):
            missing = ["image (or width and height)"]
        if missing:
            raise IglFaceError(f"{self.path}: manifest has no column {', '.join(missing)} (it needs id, "
                               "landmarks and image, or id, landmarks, width and height; subject optional)")
        self.total = self._count()

    # ---- manifests ----------------------------------------------------------------------------
    def _manifest_columns(self) -> list[str]:
        import pyarrow as pa

        try:
            if self.kind == "parquet":
                import pyarrow.parquet as pq

                return list(pq.ParquetFile(self.path).schema_arrow.names)
            with open(self.path, "rb") as fh:
                first = fh.readline().decode("utf-8-sig").strip()
        except (OSError, pa.ArrowException, UnicodeDecodeError) as exc:
            raise IglFaceError(f"{self.path}: cannot read the manifest: {_reason(exc)}") from None
        if not first:
            raise IglFaceError(f"{self.path}: empty manifest (no header line)")
        return [c.strip().strip('"') for c in first.split("\t" if self.path.endswith(".tsv") else ",")]

    def _count(self) -> int | None:
        if self.kind == "parquet":
            import pyarrow.parquet as pq

            return int(pq.ParquetFile(self.path).metadata.num_rows)
        n = 0
        with open(self.path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                n += block.count(b"\n")
            fh.seek(max(fh.tell() - 1, 0))
            if fh.read(1) not in (b"\n", b""):
                n += 1
        return max(n - 1, 0)  # an estimate for quoted newlines: used for the progress bar only

    def _manifest_batches(self) -> Iterator[Rows]:
        import pyarrow as pa
        import pyarrow.csv as pcsv

        use = [c for c in COLUMNS if c in self.columns]
        types = {c: (pa.int64() if c in ("width", "height") else pa.string()) for c in use}
        try:
            if self.kind == "parquet":
                import pyarrow.parquet as pq

                batches = pq.ParquetFile(self.path).iter_batches(batch_size=65536, columns=use)
            else:
                delim = "\t" if self.path.endswith(".tsv") else ","
                batches = pcsv.open_csv(
                    self.path, read_options=pcsv.ReadOptions(block_size=1 << 22),
                    parse_options=pcsv.ParseOptions(delimiter=delim),
                    convert_options=pcsv.ConvertOptions(column_types=types, include_columns=use,
                                                        strings_can_be_null=True))
            for b in batches:
                d = b.to_pydict()
                n = b.num_rows
                rows: Rows = {c: [None if v is None else (str(v) if types.get(c) == pa.string() else v)
                                  for v in d[c]] if c in d else [None] * n for c in COLUMNS}
                for c in ("landmarks", "image"):
                    rows[c] = [None if v in (None, "") else os.fspath(self.root / v) for v in rows[c]]
                yield rows
        except (OSError, pa.ArrowException) as exc:
            raise IglFaceError(f"{self.path}: cannot read the manifest: {_reason(exc)}") from None

    # ---- folders ------------------------------------------------------------------------------
    def _folder_batches(self) -> Iterator[Rows]:
        step = 65536
        for lo in range(0, len(self._files), step):
            rows: Rows = {c: [] for c in COLUMNS}
            for rid, lm, img in self._files[lo : lo + step]:
                rel = Path(rid)
                rows["id"].append(rid)
                rows["landmarks"].append(None if lm is None else os.fspath(lm))
                rows["image"].append(None if img is None else os.fspath(img))
                rows["width"].append(None)
                rows["height"].append(None)
                rows["subject"].append(rel.parent.as_posix())
            yield rows

    # ---- chunks -------------------------------------------------------------------------------
    def chunks(self, n: int, group_by_subject: bool = False) -> Iterator[Rows]:
        """Consecutive chunks of ``n`` rows (when grouping, each chunk ends at a subject's last
        row; a subject whose rows are not consecutive is an error)."""
        batches = self._folder_batches() if self.kind == "folder" else self._manifest_batches()
        buf: Rows = {c: [] for c in COLUMNS}
        seen: set[str] = set()
        last = None
        for b in batches:
            if group_by_subject:
                for i, s in enumerate(b["subject"]):
                    s = b["id"][i] if s is None else s
                    b["subject"][i] = s
                    if s != last:
                        if s in seen:
                            raise IglFaceError(f"{self.path}: the rows of subject {s!r} are not consecutive; "
                                               "sort the input by subject for --group-by subject")
                        seen.add(s)
                        if len(buf["id"]) >= n:
                            yield buf
                            buf = {c: [] for c in COLUMNS}
                        last = s
                    for c in COLUMNS:
                        buf[c].append(b[c][i])
                continue
            for c in COLUMNS:
                buf[c].extend(b[c])
            while len(buf["id"]) >= n:
                yield {c: v[:n] for c, v in buf.items()}
                buf = {c: v[n:] for c, v in buf.items()}
        if buf["id"]:
            yield buf


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _folder_entries(root: Path) -> list[tuple[str, Path | None, Path | None]]:
    """``(id, landmark file or None, photo or None)`` for every landmark file under ``root``
    (with its photo beside it, if any) and every photo without a landmark file of its name, in
    sorted order (hidden entries skipped)."""
    out = []
    for d, dirs, files in os.walk(root):
        dirs[:] = sorted(x for x in dirs if not x.startswith("."))
        names = [f for f in files if not f.startswith(".")]
        present = set(names)
        split = [os.path.splitext(f) for f in names]
        stems_lm = {stem for stem, ext in split if ext.lower() in LANDMARK_EXTENSIONS}
        photos: dict[str, list[str]] = {}
        for f in names:
            stem, ext = os.path.splitext(f)
            if ext.lower() in IMAGE_EXTENSIONS and stem not in stems_lm:
                photos.setdefault(stem, []).append(f)
        rel_dir = Path(d).relative_to(root)
        for f in sorted(names):
            stem, ext = os.path.splitext(f)
            if ext.lower() in LANDMARK_EXTENSIONS:
                out.append(((rel_dir / stem).as_posix(), Path(d) / f, _image_beside(Path(d), stem, present)))
            elif stem in photos:
                rid = (rel_dir / (stem if len(photos[stem]) == 1 else f)).as_posix()
                out.append((rid, None, Path(d) / f))
    return out


def _image_beside(folder: Path, stem: str, present: set[str]) -> Path | None:
    for ext in IMAGE_EXTENSIONS:
        for e in (ext, ext.upper()):
            if stem + e in present:
                return folder / (stem + e)
    return None
