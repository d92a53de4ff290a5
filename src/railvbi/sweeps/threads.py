"""Threads of the numerical libraries and the memory allocator of a sweep's processes (no numpy
import here: the CLI sets the threads before numpy is loaded).

A sweep's parallelism is over its analyses (``--jobs`` processes); an analysis of the fast
engine is many small matrix products (time steps x a few modes), which the BLAS library's own
threads slow down (measured on 2 cores, one analysis of the 20 m HSLM sweep: a (30 551 x 40) by
(40 x 6) product in 7.0 ms with OpenBLAS' default threads, 1.2 ms with one; the whole sweep took
26 s of CPU instead of 14.7 s). So each process of a fast-engine sweep uses one BLAS thread, and
each of ``jobs`` step-engine processes cpus // jobs. A variable the user set is kept.

Memory: an analysis allocates and frees arrays of a few MB (modal forces, nodal loads, histories);
glibc's malloc hands blocks above its mmap threshold back to the system at each free, so each new
array is paged in again. :func:`keep_freed_memory` raises the thresholds (glibc's ``mallopt``;
elsewhere nothing): on the 610-analysis sweep 52 000 minor page faults instead of 263 000 and
14.1 s of CPU instead of 16.1 s (the same machine, one job).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
from collections.abc import Iterator

BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_threads(engine: str, jobs: int, cpus: int | None = None) -> int:
    """BLAS threads per process of a sweep (module docstring)."""
    if engine == "fast":
        return 1
    return max(1, (cpus or os.cpu_count() or 1) // max(1, jobs))


def thread_environment(engine: str, jobs: int) -> dict[str, str]:
    """The BLAS variables to set for a sweep's processes: those the user has not set."""
    n = str(blas_threads(engine, jobs))
    return {k: n for k in BLAS_VARIABLES if k not in os.environ}


_SET_BEFORE_NUMPY: list[tuple[str, int]] = []  # (engine, jobs) of apply_thread_environment


def apply_thread_environment(engine: str, jobs: int) -> None:
    """Set :func:`thread_environment` in os.environ for this process and its workers (the CLI,
    before numpy is imported); noted for :func:`start_method` when numpy was not yet loaded
    (its BLAS then reads them)."""
    import sys

    os.environ.update(thread_environment(engine, jobs))
    if "numpy" not in sys.modules:
        _SET_BEFORE_NUMPY.append((engine, jobs))


def start_method(engine: str, jobs: int) -> str:
    """How a sweep's worker processes start: ``"fork"`` where that is safe and gives them what
    spawned ones would have, else ``"spawn"``.

    A forked worker starts with this process's imports (numpy, scipy, railvbi: half a second of
    a spawned worker's start on a quiet machine, a second on a loaded one) but also with its BLAS
    library as this process configured it and with none of its other threads. So fork only on
    Linux (elsewhere fork is unsafe or absent), with this process single-threaded, and when the
    BLAS variables were set for this sweep before numpy was loaded (``railvbi sweep``:
    :func:`apply_thread_environment`); the Python API, whose caller may have loaded numpy with
    other threads, gets spawned workers."""
    if not can_fork():
        return "spawn"
    if (engine, jobs) not in _SET_BEFORE_NUMPY or thread_environment(engine, jobs):
        return "spawn"
    return "fork"


@contextlib.contextmanager
def child_threads(engine: str, jobs: int) -> Iterator[None]:
    """os.environ with :func:`thread_environment` while worker processes are started (they
    inherit it), as it was afterwards."""
    env = thread_environment(engine, jobs)
    os.environ.update(env)
    try:
        yield
    finally:
        for k in env:
            os.environ.pop(k, None)


_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3  # glibc malloc.h
KEEP_BYTES = 256 << 20  # blocks up to this size are reused, not unmapped


def keep_freed_memory() -> bool:
    """Let this process reuse the memory it frees (module docstring): glibc's mallopt with the
    mmap and trim thresholds at KEEP_BYTES. Returns whether it applied (False: not glibc)."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, KEEP_BYTES) == 1
    ok = mallopt(_M_TRIM_THRESHOLD, KEEP_BYTES) == 1 and ok
    return mallopt(_M_TOP_PAD, 64 << 20) == 1 and ok


def can_fork() -> bool:
    """Whether this process may fork workers: on Linux, with no thread but this one running (a
    forked child has only the thread that forked; a lock another thread held stays locked)."""
    import sys
    import threading

    return sys.platform == "linux" and threading.active_count() == 1
