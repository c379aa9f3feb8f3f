"""Map a function over jobs in worker processes (the IPOPT reference runs one core per process)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor


def process_map(fn: Callable, jobs: Sequence, workers: int) -> list:
    """``[fn(j) for j in jobs]``, in ``workers`` processes when that is > 1 and there are jobs to share.

    Processes are spawned, not forked: forking a process that has started JAX's thread
    pools can deadlock. ``fn`` must be a module-level function.
    """
    if workers > 1 and len(jobs) > 1:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            return list(pool.map(fn, jobs))
    return [fn(j) for j in jobs]
