"""`run_pool`, the worker pool of `slotvla demos` and `slotvla annotate`: every event a worker emits
reaches the parent (those emitted just before a job returns too), results keep the jobs' order, and
the workers' CPU seconds are counted."""

import time

from slotvla.data.pool_events import emit, run_pool


def busy_job(n: int) -> int:
    """Emit n events, burn some CPU, emit a last event right before returning."""
    for i in range(n):
        emit(("tick", f"job{n}", i))
    end = time.process_time() + 0.2
    while time.process_time() < end:
        pass
    emit(("end", f"job{n}", n))
    return n * n


def test_every_event_reaches_the_parent_and_results_keep_the_jobs_order():
    events = []
    run = run_pool(busy_job, [3, 1, 2], workers=2, on_event=lambda *e: events.append(e))
    assert run.results == [9, 1, 4]
    assert sorted(e for e in events if e[0] == "end") == [("end", "job1", 1), ("end", "job2", 2), ("end", "job3", 3)]
    ticks = sorted(("tick", f"job{n}", i) for n in (3, 1, 2) for i in range(n))
    assert sorted(e for e in events if e[0] == "tick") == ticks
    # three jobs of 0.2 CPU s each, counted once, from the reaped workers (their start-up took ~0.08 s
    # each here); counted twice they would be 1.2 at least
    assert 0.55 <= run.cpu_s < 1.2
    assert run.wall_s > 0
