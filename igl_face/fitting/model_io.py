"""Loading, saving and fetching morphable models.

``load_model("sfm")`` creates the registered model loader plugin of that name and loads it; a path
ending in ``.npz`` is read by the ``npz`` loader (the format is documented in
``igl_face_plugins.model_npz``). Loaded models are cached per process, keyed on the loader, its
parameters and the size and modification time of its files, since tests and fits load them often;
models are immutable, so sharing one is safe.

``fetch_model("sfm")`` downloads the model files from the eos repository at a pinned commit,
checks each against a pinned SHA-256 and moves it into ``cache_dir()/sfm``.
"""

from __future__ import annotations

import functools
import hashlib
import http.client
import os
import shutil
import tempfile
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from igl_face.errors import ModelError
from igl_face.fitting.model import MorphableModel
from igl_face.registry import registry

ENV_MODEL_URL = "IGL_FACE_MODEL_URL"

EOS_COMMIT = "6d0b03eb2bab6269dbba6f46c85db0d650de660a"
"""The eos commit the SFM files are fetched from (``share/`` folder).

A commit of eos's model format version 4 (eos 1.4 and later), whose ``share/`` folder holds the
``sfm_*`` files. The SHA-256 of each file, not the commit, is what guarantees the bytes: they are
those of the copies the project is tested with.
"""

SOURCES: dict[str, dict[str, Any]] = {
    "sfm": {
        "base_url": f"https://raw.githubusercontent.com/patrikhuber/eos/{EOS_COMMIT}/share",
        "files": {
            "sfm_shape_3448.bin": "43750338ae533e7fb981e924b6f67ebde3d292f15ec4fc886ae5af14308ad980",
            "expression_blendshapes_3448.bin":
                "a77c81712fc5e8b08a1be4cd2824d51514e5bde6578109ae5240dfb3489efd43",
            "ibug_to_sfm.txt": "810810c457184526c7d54305ecbc5da764e2431b5e66025d921a7d424aebfac9",
            "sfm_model_contours.json": "c9e69bfa995ab19ac6b27abb07729eb0520a00bb192be12426ca6bce76f3fded",
            "sfm_3448_edge_topology.json":
                "5934e5ec34dd6779fda06d28a1f8d02ca9a238bff882e5ccd6da5af9fffe61d5",
            "sfm_reference.obj": "1ac929fc7db5a2ec5a1bc9160b92cf8478a360866422a35105717dbc5992ca56",
            "sfm_reference_annotated.obj":
                "f4b016f7f9442658c81855695ba591affab79066cbf0de937a3802ae27fdb9cf",
            "sfm_reference_symmetry.txt":
                "d26e02dbb2cf72bfa88bc6bf6f175bf261bae7aff00509cc0ff277675f2fff47",
        },
        "licence": "Surrey Face Model: free for non-commercial use only (see the eos repository).",
    },
}
"""Downloadable models: where their files live and the SHA-256 of each."""


def load_model(name_or_path: str | os.PathLike[str] = "sfm", **params: Any) -> MorphableModel:
    """The morphable model of a registered loader (``"sfm"``, ``"npz"``, ...) or an ``.npz`` file.

    ``params`` go to the loader plugin (for example ``load_model("sfm", expressions=False)``).
    Raises ``ModelError`` when the model's files are missing, corrupted or inconsistent.
    """
    s = os.fspath(name_or_path)
    if s.lower().endswith(".npz"):
        if "path" in params:
            raise ModelError(f"load_model({s!r}): give the .npz file once, not also path=")
        name, params = "npz", {**params, "path": s}
    elif os.sep in s or "/" in s or Path(s).suffix:
        raise ModelError(f"{s}: not a model file igl-face can read (expected a .npz file or a model "
                         f"name: {', '.join(registry.names('model'))}; for a folder of Surrey Face Model "
                         "files use load_model('sfm', path=FOLDER))")
    else:
        name = s
    loader = registry.create("model", name, **params)
    files = getattr(loader, "source_files", None)
    if files is None:
        return loader.load()  # type: ignore[attr-defined]
    try:
        key = tuple(sorted(params.items()))
        hash(key)
    except TypeError:
        return loader.load()  # type: ignore[attr-defined]
    stamp = tuple(_stamp(p) for p in files())
    return _load_cached(name, key, stamp)


def _stamp(p: Path) -> tuple[str, int, int]:
    try:
        st = p.stat()
    except OSError:
        return (os.fspath(p), -1, -1)
    return (os.fspath(p.resolve()), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _load_cached(name: str, key: tuple, stamp: tuple) -> MorphableModel:
    return registry.create("model", name, **dict(key)).load()  # type: ignore[attr-defined]


def clear_model_cache() -> None:
    """Forget the models loaded so far."""
    _load_cached.cache_clear()


def save_model_npz(model: MorphableModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` in igl-face's ``.npz`` format (the ``npz`` model plugin's writer), atomically."""
    return registry.get("model", "npz").save(model, path)


# ---- fetching -----------------------------------------------------------------------------------
def fetch_model(
    name: str = "sfm",
    *,
    base_url: str | None = None,
    dest: str | os.PathLike[str] | None = None,
    timeout: float = 60.0,
) -> Path:
    """Download model ``name``'s files, check their SHA-256, and store them; return the folder.

    ``base_url`` (default: ``IGL_FACE_MODEL_URL``, then the pinned eos commit on GitHub) is the URL
    of the folder holding the files; ``dest`` defaults to ``cache_dir()/name``. Files already there
    with the right checksum are kept. The others are downloaded beside the folder and moved in only
    once every one has been verified: a failed download or a checksum mismatch raises ``ModelError``
    and stores nothing.
    """
    from igl_face.data import cache_dir

    if name not in SOURCES:
        raise ModelError(f"no downloadable model named {name!r}; known: {', '.join(SOURCES)}")
    src = SOURCES[name]
    base = (base_url or os.environ.get(ENV_MODEL_URL) or src["base_url"]).rstrip("/")
    folder = Path(dest).expanduser() if dest is not None else cache_dir() / name
    todo = {f: sha for f, sha in src["files"].items()
            if not ((folder / f).is_file() and _sha256(folder / f) == sha)}
    if not todo:
        return folder
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}-fetch-", dir=folder.parent))
    except OSError as exc:
        raise ModelError(
            f"cannot create the model folder {os.fspath(folder)!r}: {exc.strerror or exc}"
        ) from None
    try:
        for fname, sha in todo.items():
            _download(f"{base}/{fname}", staging / fname, sha, timeout)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            for fname in todo:
                os.replace(staging / fname, folder / fname)
        except OSError as exc:
            reason = exc.strerror or exc
            raise ModelError(f"cannot store the model in {os.fspath(folder)!r}: {reason}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _download(url: str, target: Path, sha: str, timeout: float) -> None:
    h = hashlib.sha256()
    with open(target, "wb") as out:
        try:
            with urllib.request.urlopen(url, timeout=timeout) as resp:
                for block in iter(lambda: resp.read(1 << 20), b""):
                    h.update(block)
                    out.write(block)
        except urllib.error.HTTPError as exc:
            raise ModelError(f"cannot download {url}: HTTP {exc.code} {exc.reason}") from None
        except (urllib.error.URLError, OSError, ValueError, http.client.HTTPException) as exc:
            reason = getattr(exc, "reason", None) or exc
            raise ModelError(f"cannot download {url}: {reason} (no network, or a wrong --url?)") from None
    if h.hexdigest() != sha:
        raise ModelError(
            f"{url}: SHA-256 mismatch (got {h.hexdigest()}, expected {sha}); the download is "
            "corrupted or not the pinned file, and nothing was stored"
        )


__all__ = [
    "EOS_COMMIT",
    "SOURCES",
    "clear_model_cache",
    "fetch_model",
    "load_model",
    "save_model_npz",
]
