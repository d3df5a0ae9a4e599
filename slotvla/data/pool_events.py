"""Data worker pools: progress events from the workers to the parent, and the pool's CPU time.

Shared by `slotvla demos` and `slotvla annotate`: each maps its jobs over a spawned pool
(`run_pool`) whose initializer keeps a queue; workers `emit` events the parent turns into a progress
bar, and the workers' CPU seconds (`slotvla.cpu_time`) are the job's cost.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from slotvla.cpu_time import children_cpu_s

_queue = None  # this worker's end of the parent's progress queue (set by the pool initializer)


def init_worker(queue) -> None:
    """Pool initializer: keep the progress queue, and send the worker's stdout to stderr.

    LIBERO and robosuite print to stdout; the parent's stdout is reserved for `--json`.
    """
    import os

    global _queue
    _queue = queue
    os.dup2(2, 1)


def emit(event: tuple) -> None:
    """Send one (kind, name, value) event to the parent; a no-op outside a pool worker."""
    if _queue is not None:
        _queue.put(event)


@dataclass(frozen=True)
class PoolRun:
    results: list  # fn(job) for each job, in the jobs' order
    cpu_s: float  # the workers' user + system CPU seconds, counted once they were reaped
    wall_s: float


def run_pool(fn: Callable, jobs: Sequence, workers: int, on_event: Callable[[str, str, object], None]) -> PoolRun:
    """Map `fn` (a module-level function, since workers are spawned) over `jobs`, one job at a time
    per worker, calling `on_event(kind, name, value)` in this process for each event a worker emits."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()

    def drain() -> None:
        while not queue.empty():
            on_event(*queue.get())

    start = time.perf_counter()
    cpu0 = children_cpu_s()
    with ctx.Pool(max(1, workers), initializer=init_worker, initargs=(queue,)) as pool:
        pending = pool.map_async(fn, jobs, chunksize=1)
        while not pending.ready():
            drain()
            time.sleep(0.2)
        results = pending.get()
        drain()  # what the last job emitted before it returned, before join: a full queue pipe blocks exit
        pool.close()
        pool.join()  # reaped workers count in RUSAGE_CHILDREN
    drain()
    return PoolRun(results, children_cpu_s() - cpu0, time.perf_counter() - start)
