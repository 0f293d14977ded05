"""Thread limits around hot paths: small dense algebra is many times slower with several BLAS threads.

``single_blas_thread()`` is the one place the project limits BLAS (through threadpoolctl): thin
dense products, back-substitutions and the small solves of a fit run faster on one thread, and do
not stall when the cores are busy (a spinning BLAS worker starves the compiled kernels' threads).
"""

from __future__ import annotations

import contextlib
import functools
from typing import Any


@functools.cache
def _controller() -> Any:
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def single_blas_thread() -> contextlib.AbstractContextManager:
    """A context in which BLAS runs on one thread (a no-op where threadpoolctl cannot see the BLAS)."""
    try:
        return _controller().limit(limits=1, user_api="blas")
    except Exception:  # threadpoolctl unable to inspect this BLAS: run as is
        return contextlib.nullcontext()
