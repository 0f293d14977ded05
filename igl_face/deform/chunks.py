"""Threads for the compiled kernels, only where they pay (ARAP's local step and right-hand side).

``use_parallel``: numba's parallel kernels, on large inputs and at least ``PARALLEL_MIN_THREADS``
threads (the threading layer chosen when first needed, OpenMP before TBB). With fewer cores the
kernels run in ``CHUNKS`` row ranges (``run_chunked``): serially, or shared with helper threads
of a Python pool that take chunks from a counter, with no barrier, the caller taking over a chunk
a stalled helper holds; ``ChunkPolicy`` keeps whichever way is faster on this machine's load.
The partial sums are added in chunk order, so the result is the same bit for bit either way.
"""

from __future__ import annotations

import functools
import itertools
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numba
import numpy as np

__all__ = ["CHUNKED_THRESHOLD", "CHUNKS", "POLICY", "ChunkPolicy", "chunked_workers", "run_chunked",
           "settle", "use_parallel"]


PARALLEL_THRESHOLD = 20_000
"""Run the kernels in parallel threads from this many rows on (below, thread start-up costs more)."""

PARALLEL_MIN_THREADS = 4
"""...and only with at least this many numba threads (``NUMBA_NUM_THREADS``, the cores). With two,
the gain is small (47 instead of 59 ms an ARAP iteration at 112k vertices) and any other busy
process stalls every parallel region at its barrier (100 ms and more an iteration)."""


def use_parallel(rows: int) -> bool:
    """Whether a kernel over ``rows`` rows runs in parallel threads (see ``PARALLEL_THRESHOLD``).

    The first time it says yes, numba's threading layer is about to start: unless the user chose
    one (``NUMBA_THREADING_LAYER``, ``NUMBA_THREADING_LAYER_PRIORITY``) or it already runs, OpenMP
    is preferred to TBB, which warns on every run where the installed TBB is too old. Importing
    this module changes nothing in numba.
    """
    if rows < PARALLEL_THRESHOLD or numba.config.NUMBA_NUM_THREADS < PARALLEL_MIN_THREADS:
        return False
    _prefer_openmp()
    return numba.get_num_threads() >= PARALLEL_MIN_THREADS


_LAYER_CHOSEN = False


def _prefer_openmp() -> None:
    global _LAYER_CHOSEN
    if _LAYER_CHOSEN:
        return
    _LAYER_CHOSEN = True
    if {"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ):
        return
    try:
        from numba.np.ufunc import parallel as _parallel

        started = bool(getattr(_parallel, "_is_initialized", False))
    except ImportError:  # pragma: no cover - another numba layout: leave its defaults
        return
    if not started:
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


CHUNKED_THRESHOLD = 50_000
"""From this many rows on (and with fewer cores than ``PARALLEL_MIN_THREADS``), the ARAP kernels
run as ``CHUNKS`` row ranges whose partial sums are added in chunk order, serially or shared with
helper threads (``run_chunked``): the same result bit for bit either way."""

CHUNKS = 32

PROBE_EVERY = 16
"""``ChunkPolicy`` runs a kernel the other way (serial or shared) once every this many calls."""


class ChunkPolicy:
    """Threads only where they pay: per kernel, the mean time of serial and of shared runs.

    The helper threads take chunks from a shared counter; no barrier sits inside the work, so a
    helper that a busy core holds back takes fewer chunks (or none), and the caller waits at most
    for the chunks a helper has begun. Still, on a machine whose other core is busy the shared runs
    gain nothing, so each kernel keeps a running mean of both ways' times, uses the faster, and
    tries the other every ``PROBE_EVERY`` calls (the machine's load changes).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stats: dict[str, list[float]] = {}

    def choose(self, name: str) -> bool:
        """Whether the next run of kernel ``name`` is shared with helper threads."""
        with self._lock:
            st = self._stats.setdefault(name, [0.0, 0.0, 0.0, 0.0, 0.0])  # means, counts, calls
            st[4] += 1
            if st[3] == 0:
                return True
            if st[2] == 0:
                return False
            best = st[1] < st[0]
            return (not best) if st[4] % PROBE_EVERY == 0 else best

    def record(self, name: str, shared: bool, seconds: float) -> None:
        with self._lock:
            st = self._stats.setdefault(name, [0.0, 0.0, 0.0, 0.0, 0.0])
            i = 1 if shared else 0
            st[2 + i] += 1
            st[i] = seconds if st[2 + i] == 1 else 0.7 * st[i] + 0.3 * seconds


POLICY = ChunkPolicy()


def chunked_workers(rows: int) -> int:
    """Helper threads available to the chunked kernels over ``rows`` rows (-1: do not chunk)."""
    if rows < CHUNKED_THRESHOLD or use_parallel(rows):
        return -1
    return max(0, min(_numba_threads(), _cores()) - 1)


def _numba_threads() -> int:
    """numba's thread count, without starting its threading layer (the chunked kernels run on
    a Python thread pool: starting the layer would only print TBB's version warning)."""
    try:
        from numba.np.ufunc import parallel as _parallel

        if getattr(_parallel, "_is_initialized", False):
            return int(numba.get_num_threads())
    except ImportError:  # pragma: no cover - another numba layout
        pass
    return int(numba.config.NUMBA_NUM_THREADS)


@functools.cache
def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


@functools.cache
def _pool(workers: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=workers, thread_name_prefix="igl-face-kernel")


_STRAGGLERS: list[tuple[Future, np.ndarray]] = []
"""Helper tasks still finishing a chunk that the caller took over, with the array they write."""
_STRAGGLERS_LOCK = threading.Lock()


def settle(out: np.ndarray | None = None) -> None:
    """Wait for helper threads still writing a chunk the caller took over (``run_chunked`` with
    ``lazy``): all of them, or only those writing into memory shared with ``out``."""
    keep: list[tuple[Future, np.ndarray]] = []
    waiting: list[Future] = []
    with _STRAGGLERS_LOCK:
        for f, o in _STRAGGLERS:
            if not f.done():
                if out is None or np.may_share_memory(o, out):
                    waiting.append(f)
                else:
                    keep.append((f, o))
        _STRAGGLERS[:] = keep
    for f in waiting:
        f.result()


def run_chunked(kernel: Callable[..., Any], rows: int, args: tuple, workers: int, name: str = "",
                out: np.ndarray | None = None, lazy: bool = False) -> Any:
    """``sum_c kernel(*args, r0_c, r1_c)`` over ``CHUNKS`` row ranges, added in chunk order.

    ``kernel`` returns a float or a tuple of floats (summed component-wise) and writes rows
    ``r0:r1`` of ``out``. With ``workers > 0`` helper threads and ``POLICY`` choosing to share,
    the caller and the helpers take chunks in turn from a shared counter, with no barrier: once
    the counter is exhausted, the caller waits for a chunk a helper has begun at most as long as
    its own chunks took, and then computes that chunk itself (the same result bit for bit: same
    kernel, same inputs, same order). The helper's late write is waited for before returning;
    with ``lazy``, not: it may still rewrite its rows of ``out`` with the same values until
    ``settle(out)``, which the next run writing ``out`` calls first, so a helper whose core a busy
    neighbour holds back costs at most about one chunk. ``lazy`` callers must not change ``out``
    or the inputs before the next run or ``settle()`` (the ARAP loops do not, and settle before
    ``solve`` returns). Otherwise the caller runs all chunks.
    """
    settle(out)
    bounds = np.linspace(0, rows, CHUNKS + 1).astype(np.int64)
    parts: list[Any] = [None] * CHUNKS
    key = name or kernel.__name__
    shared = workers > 0 and POLICY.choose(key)
    t0 = time.perf_counter()
    if not shared:
        for c in range(CHUNKS):
            parts[c] = kernel(*args, bounds[c], bounds[c + 1])
    else:
        done = [threading.Event() for _ in range(CHUNKS)]
        errors: list[BaseException] = []
        counter = itertools.count()

        def work() -> int:
            ran = 0
            while (c := next(counter)) < CHUNKS:
                try:
                    parts[c] = kernel(*args, bounds[c], bounds[c + 1])
                    ran += 1
                except BaseException as exc:  # pragma: no cover - kernels do not raise
                    errors.append(exc)
                finally:
                    done[c].set()
            return ran

        pool = _pool(workers)
        futures = [pool.submit(work) for _ in range(workers)]
        mine = work()
        own = (time.perf_counter() - t0) / max(mine, 1)
        late = []
        for c in range(CHUNKS):
            if not done[c].wait(timeout=own):
                parts[c] = kernel(*args, bounds[c], bounds[c + 1])
                late.append(c)
        if errors:  # pragma: no cover
            raise errors[0]
        if late and lazy and out is not None:
            with _STRAGGLERS_LOCK:
                _STRAGGLERS.extend((f, out) for f in futures if not f.done())
        elif late:
            for f in futures:
                f.result()
    if workers > 0:
        POLICY.record(key, shared, time.perf_counter() - t0)
    if isinstance(parts[0], tuple):
        return tuple(float(sum(p[i] for p in parts)) for i in range(len(parts[0])))
    return float(sum(parts))
