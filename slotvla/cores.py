"""The CPU cores this process may use: its affinity mask (`taskset`, `docker --cpuset-cpus`), capped by a
cgroup v2 CPU quota (`docker --cpus`), which neither torch nor `os.cpu_count()` reads. Standard library only."""

from __future__ import annotations

import math
import os
from pathlib import Path

CPU_MAX = Path("/sys/fs/cgroup/cpu.max")  # cgroup v2: "<quota> <period>" or "max <period>"


def affinity() -> set[int]:
    """The CPUs this process may run on (all of them where the OS has no affinity masks)."""
    return set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else set(range(os.cpu_count() or 1))


def usable_cores(cpu_max: Path = CPU_MAX) -> int:
    """Cores this process may run on: its affinity mask, capped by its cgroup's CPU quota if any."""
    cores = len(affinity())
    try:
        quota, period = cpu_max.read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):  # no cgroup v2 file (not Linux, or cgroup v1): the mask alone
        pass
    return max(1, cores)
