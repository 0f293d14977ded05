"""Run a batch on Dask: a local cluster by default, or an existing one (``--scheduler``).

The driver streams the input's chunks, submits each as one task (``igl_face.batch.job.fit_chunk``)
with a bounded number in flight (so that memory stays flat however long the input), and writes
each finished chunk's rows as a Parquet part (``igl_face.batch.output``). Dask reschedules the
task of a worker that dies; since only the driver writes parts, once per chunk, the output is
exact anyway.

The local cluster (``distributed.LocalCluster``) has one single-threaded worker process per core,
listening on 127.0.0.1 with its dashboard off; its workers start with one BLAS thread
(``OMP_NUM_THREADS=1`` and friends, Dask's defaults for worker processes) and ``fit_batch`` also
limits BLAS to one thread around the fit: the batch's parallelism is the processes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict
from typing import Any

from igl_face.batch.inputs import InputSource
from igl_face.batch.job import ChunkTask, JobConfig, fit_chunk, image_sizes, read_landmarks
from igl_face.batch.output import ResultsFolder
from igl_face.errors import IglFaceError


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A ``distributed.Client`` on ``scheduler`` or on a new local cluster of ``workers``
    single-threaded processes (default: one per core), closed on exit."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise IglFaceError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    settings: dict[str, Any] = {"distributed.admin.tick.limit": "10s"}
    if _forkserver_ok():
        # Workers forked from a fork server that has imported the fitting code start in well under
        # a second, without each importing numpy, scipy and igl-face anew. Never forked from the
        # driver itself: it runs threads (Dask's event loop, progress bars, a caller's logging), and
        # a child forked while one of them holds a lock (logging's, for one) waits for it forever.
        import multiprocessing

        multiprocessing.get_context("forkserver").set_forkserver_preload(list(WARM_MODULES))
        settings["distributed.worker.multiprocessing-method"] = "forkserver"
    with dask.config.set(settings):
        # The scheduler's HTTP routes (health, metrics; no dashboard without bokeh) on a free
        # loopback port: None would mean 8787, and a warning whenever another job holds it.
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", scheduler_port=0, silence_logs=logging.ERROR,
                               memory_limit=0)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


WARM_MODULES = ("pyarrow.parquet", "igl_face.batch.schema", "igl_face.fitting.batch_fit")
"""What the workers run, imported once by the fork server (and by the driver) before any work."""


def _forkserver_ok() -> bool:
    """Start the local workers from a fork server: where there is one (Linux), unless the user
    configured another start method."""
    import multiprocessing

    import dask

    return (sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods()
            and dask.config.get("distributed.worker.multiprocessing-method", "spawn") == "spawn")


def _warm() -> None:
    """Import what the workers run."""
    import importlib

    for name in WARM_MODULES:
        importlib.import_module(name)


def _progress(total: int | None) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="face", unit_scale=True, smoothing=0.1, dynamic_ncols=True,
                disable=None, file=sys.stderr, desc="fit-batch")


def run_batch(input_path: str, out: str, *, config: JobConfig, chunk: int = 1000,
              scheduler: str | None = None, workers: int | None = None, ship_landmarks: bool = False,
              progress: bool = True) -> dict[str, Any]:
    """Fit every face of ``input_path`` into the results folder ``out``; returns a summary
    (rows, chunks, status counts, seconds, faces per second, peak memory per worker)."""
    t0 = time.perf_counter()
    if not (isinstance(chunk, int) and chunk >= 1):
        raise IglFaceError(f"--chunk must be a positive integer, got {chunk!r}")
    if workers is not None and workers < 1:
        raise IglFaceError(f"--workers must be a positive integer, got {workers!r}")
    source = InputSource(input_path)
    model = _check_config(config)
    from igl_face.batch.detect import check_chunk, check_input, ship_refusal

    check_input(source, config.detector, ship_landmarks)
    _warm()
    # the results are made from the model: they carry its terms of use (the SFM's: non-commercial)
    run = {"input": source.fingerprint, "chunk": chunk, "config": asdict(config),
           "model_licence": model.licence}
    folder = ResultsFolder(out, run)
    done = folder.done()
    counts: dict[str, int] = {}
    rows_total = 0
    n_chunks = 0
    bar = _progress(source.total) if progress else None
    with dask_client(scheduler, workers) as client:
        from distributed import wait

        n_workers = max(len(client.scheduler_info().get("workers", {})), 1)
        limit = 2 * n_workers + 1
        inflight: dict[Any, int] = {}

        def collect(futures: set) -> None:
            for f in futures:
                idx = inflight.pop(f)
                try:
                    table = f.result()
                except IglFaceError:
                    raise
                except Exception as exc:  # a chunk failed as a whole (e.g. killed its workers)
                    raise IglFaceError(f"chunk {idx}: {type(exc).__name__}: {exc}") from None
                folder.write_part(idx, table)
                for s, c in zip(*_status_counts(table), strict=True):
                    counts[s] = counts.get(s, 0) + c
                if bar is not None:
                    bar.update(table.num_rows)

        for idx, rows in enumerate(source.chunks(chunk, config.group_by_subject)):
            n_chunks += 1
            rows_total += len(rows["id"])
            if idx in done:
                if bar is not None:
                    bar.update(len(rows["id"]))
                continue
            task = ChunkTask(idx, rows, config)
            if ship_landmarks:  # the workers then read no file at all
                task.landmarks, task.errors = read_landmarks(rows["landmarks"])
                ship_refusal(rows, task.errors)  # photos without landmarks: not read
                sizes = image_sizes(rows, task.errors)
                rows["width"], rows["height"] = sizes[:, 0].tolist(), sizes[:, 1].tolist()
            else:
                check_chunk(rows, config.detector)
            fut = client.submit(fit_chunk, task, key=f"igl-face-chunk-{idx:06d}-{os.getpid()}-{t0}",
                                pure=False)
            inflight[fut] = idx
            if len(inflight) >= limit:
                collect(wait(list(inflight), return_when="FIRST_COMPLETED").done)
        while inflight:
            collect(wait(list(inflight), return_when="FIRST_COMPLETED").done)
        peak, cpu = _worker_usage_all(client)
    if bar is not None:
        bar.close()
    seconds = time.perf_counter() - t0
    resumed = sum(1 for i in range(n_chunks) if i in done)
    summary = {"rows": rows_total, "chunks": n_chunks, "resumed_chunks": resumed, "status": counts,
               "seconds": seconds, "faces_per_second": rows_total / seconds if seconds > 0 else 0.0,
               "workers": n_workers, "peak_worker_memory_mb": peak, "worker_cpu_seconds": cpu}
    folder.finish(rows_total, n_chunks, summary)
    return summary


def _status_counts(table: Any) -> tuple[list[str], list[int]]:
    import pyarrow.compute as pc

    vc = pc.value_counts(table["status"])
    return [str(v) for v in vc.field("values").to_pylist()], [int(c) for c in vc.field("counts").to_pylist()]


def _check_config(config: JobConfig) -> Any:
    """Fail before starting workers for an unknown model, stage name or parameter; the model."""
    from igl_face.fitting.api import _check_model
    from igl_face.fitting.driver import make_fitter
    from igl_face.fitting.model_io import load_model

    model = _check_model(load_model(config.model))
    make_fitter(model, **config.fit_options())
    return model


def _worker_usage() -> tuple[float, float]:
    """This process's peak resident memory (MB) and CPU seconds (user + system)."""
    import resource

    u = resource.getrusage(resource.RUSAGE_SELF)
    mb = u.ru_maxrss / 1024.0 if sys.platform != "darwin" else u.ru_maxrss / 2**20
    return mb, u.ru_utime + u.ru_stime


def _worker_usage_all(client: Any) -> tuple[float, float]:
    """The largest peak memory (MB) of the workers and their CPU seconds in all."""
    try:
        usage = client.run(_worker_usage)
    except Exception:  # a worker went away while asked: report what is known
        return float("nan"), float("nan")
    if not usage:
        return float("nan"), float("nan")
    return max(u[0] for u in usage.values()), sum(u[1] for u in usage.values())
