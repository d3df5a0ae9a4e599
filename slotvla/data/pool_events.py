"""Progress events from data worker processes to the parent (their CPU time: `slotvla.cpu_time`).

Shared by `slotvla demos` and `slotvla annotate`: each spawns a pool whose initializer keeps a queue;
workers `emit` events the parent turns into a progress bar.
"""

from __future__ import annotations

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
