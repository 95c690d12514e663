"""Threads for the compiled kernels, which release the GIL (Cython ``nogil``).

The callers split their work so that each part writes its own rows and reads only what
every part reads: the parts then give the same bits as one call, whatever their number.
One thread in a pool's worker process (``--jobs`` workers are the parallelism there).
"""

from __future__ import annotations

MAX_THREADS = 4
_POOL: list = []


def cores() -> int:
    """Threads to use: the machine's cores up to :data:`MAX_THREADS`, 1 in a worker process."""
    import multiprocessing
    import os

    if multiprocessing.parent_process() is not None:
        return 1
    return max(1, min(os.cpu_count() or 1, MAX_THREADS))


def pool():
    """The process' one thread pool (``cores()`` threads), made on first use."""
    if not _POOL:
        from concurrent.futures import ThreadPoolExecutor

        _POOL.append(ThreadPoolExecutor(cores(), thread_name_prefix="heikkila-kernel"))
    return _POOL[0]


def in_parts(fn, cuts) -> list:
    """``[fn(a, b) for a, b in consecutive pairs of cuts]``: the first part in the calling
    thread, the others on the pool; the results in order."""
    futures = [pool().submit(fn, a, b) for a, b in zip(cuts[1:-1], cuts[2:])]
    return [fn(cuts[0], cuts[1])] + [f.result() for f in futures]
