"""Concurrent client threads behind one start barrier: the load that `slotvla bench` and the websocket
comparison drive."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


def run_clients(n: int, client: Callable[[int, threading.Barrier], None]) -> float:
    """Run `client(i, start)` for i in range(n), one daemon thread each. Every client waits on `start`
    once it is ready (connected, warmed up); the clock starts when all have. -> wall seconds from then
    until the last client ends. The first client error is raised here, after the others stop."""
    start = threading.Barrier(n + 1)
    errors: list[BaseException] = []

    def guarded(i: int) -> None:
        try:
            client(i, start)
        except BaseException as exc:
            errors.append(exc)
            start.abort()  # the others, and this thread's caller, stop waiting

    threads = [threading.Thread(target=guarded, args=(i,), daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    start.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    if errors:
        raise errors[0]
    return wall
