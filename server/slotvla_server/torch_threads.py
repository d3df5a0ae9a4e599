"""How many threads torch gets in `slotvla serve`, and the per-thread CPU state set before it starts.

Default: one per core this process may use, the affinity mask (`taskset`, `docker --cpuset-cpus`)
capped by a cgroup CPU quota (`docker --cpus`), which torch's own default does not read.

The CPU's flush-denormals-to-zero flags are per thread, and torch's OpenMP workers copy them from the
thread that starts them, at their first parallel region: set on the model's thread after that, they
reach the calling thread only, and the workers' share of every step runs on denormal floats, several
times slower on x86 (the trained tiny ORC has such activations). So they are set before any torch work.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

CPU_MAX = Path("/sys/fs/cgroup/cpu.max")  # cgroup v2: "<quota> <period>" or "max <period>"


def usable_cores(cpu_max: Path = CPU_MAX) -> int:
    """Cores this process may run on: its affinity mask, capped by its cgroup's CPU quota if any."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        quota, period = cpu_max.read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):  # no cgroup v2 file (not Linux, or cgroup v1): the mask alone
        pass
    return max(1, cores)


def configure_torch(threads: int | None = None) -> int:
    """Before the policy loads, on the thread that will run it: flush denormals, set torch's
    intra-op threads (None: `usable_cores()`); returns the thread count."""
    import torch

    torch.set_flush_denormal(True)
    n = threads or usable_cores()
    torch.set_num_threads(n)
    return n
