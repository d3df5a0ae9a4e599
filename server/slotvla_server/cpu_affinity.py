"""Which CPU cores a process runs on: `slotvla bench --server-cpus 0 --client-cpus 1`.

On a small VM, waking a thread on the other vCPU goes through the hypervisor: on this project's
2-vCPU machine a bare gRPC round trip costs ~1.0 ms across vCPUs and ~0.6 ms with client and server
on one (docs/benchmarks/pinned/). A robot controller beside its policy server can share a core,
because it waits while the server steps; many clients against one server want it on its own core.

Linux only (`sched_setaffinity`); a deployed server is pinned from outside, with `taskset -c 0
slotvla serve ...` or `docker run --cpuset-cpus 0`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator


def parse_cpus(text: str) -> tuple[int, ...]:
    """'0', '0,2' or '0-3,6' -> the sorted CPU numbers; ValueError saying what was expected."""
    want = "expected CPU numbers such as '0', '0,2' or '0-3'"
    cpus: set[int] = set()
    for part in str(text).split(","):
        first, sep, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last) if sep else int(first)
        except ValueError:
            raise ValueError(f"CPU list {text!r} is not understood: {want}") from None
        if lo < 0 or hi < lo:
            raise ValueError(f"CPU range {part.strip()!r} in {text!r} is empty or negative: {want}")
        cpus.update(range(lo, hi + 1))
    return tuple(sorted(cpus))


def available_cpus() -> tuple[int, ...]:
    """The cores this process may run on now."""
    _need_linux()
    return tuple(sorted(os.sched_getaffinity(0)))


def check_available(cpus: tuple[int, ...]) -> None:
    """ValueError if a core in `cpus` is not one this process may use."""
    have = available_cpus()
    missing = sorted(set(cpus) - set(have))
    if missing:
        raise ValueError(f"CPUs {missing} are not available here; this process may use {list(have)}")


def pin_calling_thread(cpus: tuple[int, ...]) -> None:
    """For a fork child before exec (`preexec_fn`): its one thread, and so the program it runs."""
    os.sched_setaffinity(0, cpus)


@contextlib.contextmanager
def pinned(cpus: tuple[int, ...] | None) -> Iterator[None]:
    """Run every thread of this process, and the threads it starts meanwhile, on `cpus`; each thread's
    old mask comes back on exit (threads started meanwhile get the process's old mask). None: no change."""
    if cpus is None:
        yield
        return
    check_available(cpus)
    before = {tid: os.sched_getaffinity(tid) for tid in _threads()}
    default = os.sched_getaffinity(0)
    for tid in before:
        os.sched_setaffinity(tid, cpus)
    try:
        yield
    finally:
        for tid in _threads():
            with contextlib.suppress(ProcessLookupError):  # the thread ended meanwhile
                os.sched_setaffinity(tid, before.get(tid, default))


def _threads() -> list[int]:
    return [int(tid) for tid in os.listdir("/proc/self/task")]


def _need_linux() -> None:
    if not hasattr(os, "sched_setaffinity") or not os.path.isdir("/proc/self/task"):
        raise ValueError("CPU pinning needs Linux (sched_setaffinity and /proc); leave the CPU lists out")
