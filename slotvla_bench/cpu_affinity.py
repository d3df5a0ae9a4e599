"""Which CPU cores a process runs on: `slotvla bench --server-cpus 0 --client-cpus 1`.

On a small VM, waking a thread on the other vCPU goes through the hypervisor, which a context switch
on one core does not. A robot controller beside its policy server can share a core, because it waits
while the server steps; many clients against one server want the server on a core of its own. The
serving benchmark has both cases measured (docs/benchmarks.md).

Linux only (`sched_setaffinity`). A deployed server is pinned from outside, with `taskset -c 0
slotvla serve ...` or `docker run --cpuset-cpus 0`; a child started by `slotvla_server.spawn` with
`cpus=` is pinned between fork and exec. torch sizes its thread pool by the cores a process
may use when it starts, so a server pinned before it starts needs no `--torch-threads`.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator

_PART = re.compile(r"([0-9]+)(?:-([0-9]+))?")  # ASCII digits only: int() would also take '1_0' or '+1'
_MAX_CPU = 1 << 16  # far above any machine's count; keeps '0-100000000' from building a huge set


def parse_cpus(text: str) -> tuple[int, ...]:
    """'0', '0,2' or '0-3,6' -> the sorted CPU numbers; ValueError saying what was expected."""
    want = "expected CPU numbers such as '0', '0,2' or '0-3'"
    cpus: set[int] = set()
    for part in str(text).split(","):
        match = _PART.fullmatch(part.strip())
        if match is None:
            raise ValueError(f"CPU list {text!r} is not understood: {want}")
        lo = int(match[1])
        hi = int(match[2]) if match[2] is not None else lo
        if hi < lo:
            raise ValueError(f"CPU range {part.strip()!r} in {text!r} is empty: {want}")
        if hi >= _MAX_CPU:
            raise ValueError(f"CPU {hi} in {text!r} is beyond any machine's cores: {want}")
        cpus.update(range(lo, hi + 1))
    return tuple(sorted(cpus))


def available_cpus() -> tuple[int, ...]:
    """The cores this process may run on now."""
    _need_linux()
    return tuple(sorted(os.sched_getaffinity(0)))


def check_available(cpus: tuple[int, ...]) -> None:
    """ValueError if `cpus` is empty or names a core this process may not use."""
    if not cpus:
        raise ValueError("the CPU list is empty; expected at least one core, such as (0,)")
    have = available_cpus()
    missing = sorted(set(cpus) - set(have))
    if missing:
        raise ValueError(f"CPUs {missing} are not available here; this process may use {list(have)}")


@contextlib.contextmanager
def pinned(cpus: tuple[int, ...] | None) -> Iterator[None]:
    """Run every thread of this process, and the threads it starts meanwhile, on `cpus`. On exit each
    thread gets its old mask back; threads started meanwhile get the calling thread's. None: no change."""
    if cpus is None:
        yield
        return
    check_available(cpus)
    default = os.sched_getaffinity(0)
    before: dict[int, set[int]] = {}
    try:
        for tid in _threads():
            with contextlib.suppress(ProcessLookupError):  # a thread may end while we go through them
                before[tid] = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, cpus)
        yield
    finally:
        for tid in _threads():
            with contextlib.suppress(ProcessLookupError):
                os.sched_setaffinity(tid, before.get(tid, default))


def _threads() -> list[int]:
    return [int(tid) for tid in os.listdir("/proc/self/task")]


def _need_linux() -> None:
    if not hasattr(os, "sched_setaffinity") or not os.path.isdir("/proc/self/task"):
        raise ValueError("CPU pinning needs Linux (sched_setaffinity and /proc); leave the CPU lists out")
