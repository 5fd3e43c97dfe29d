"""Worker processes for the data jobs (world generation, scene index, BEV rasters, references, scoring).

On a small machine the processes of a pool are what shares the cores, so each worker runs with one
thread: torch's intra-op pool and the BLAS/OpenMP pools numpy and scipy load are limited to 1 in
the worker (``threadpoolctl``), where by default each would start one thread per core and the
processes would oversubscribe the cores. The training stages do the opposite: one process, torch's
intra-op threads on every core (torch's default), data loading in-process (``data.num_workers=0``).

A worker dies with the process that started it (Linux's ``PR_SET_PDEATHSIG``): a ``kill -9`` of
``walt-train`` leaves no orphaned worker behind, which would hold the stage entry's lock (a forked
worker inherits its file descriptor) and keep the next run waiting.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from concurrent.futures import ProcessPoolExecutor

THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def die_with_parent(parent: int) -> None:
    """Linux: have the kernel send this process SIGKILL when its parent exits; exit now if the parent
    ``parent`` is already gone (it died before the request). Elsewhere nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def worker_start(parent: int) -> None:
    """A pool worker's initializer: it dies with ``parent`` and computes on one thread."""
    die_with_parent(parent)
    one_thread()


def one_thread() -> None:
    """Limit this process to one compute thread (a pool initializer): the pools of libraries already
    loaded through ``threadpoolctl`` and torch, those loaded later through the environment."""
    from threadpoolctl import threadpool_limits

    os.environ.update(dict.fromkeys(THREAD_VARIABLES, "1"))
    threadpool_limits(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def process_pool(workers: int, spawn: bool = False) -> ProcessPoolExecutor:
    """``workers`` one-thread processes (``spawn``: fresh interpreters instead of forks)."""
    context = mp.get_context("spawn") if spawn else None
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=worker_start, initargs=(os.getpid(),)
    )
