"""How many threads torch gets in `slotvla serve`, and the per-thread CPU state set before it starts.

Default: one per core this process may use, the affinity mask (`taskset`, `docker --cpuset-cpus`)
capped by a cgroup CPU quota (`docker --cpus`), which torch's own default does not read.

The CPU's flush-denormals-to-zero flags are per thread, and torch's OpenMP workers copy them from the
thread that starts them, at their first parallel region: set on the model's thread after that, they
reach the calling thread only, and the workers' share of every step runs on denormal floats, several
times slower on x86 (the trained tiny ORC has such activations). So they are set before any torch work.

OpenMP's wait policy: libgomp's default has an idle worker spin for 300,000 rounds (a few ms) before it
sleeps. On a machine whose cores are also busy with other work (clients, simulators, other jobs), a
teammate is often preempted, and every barrier of the step then spins out in full: measured on this
project's 2-core VM under other jobs' load, a batch-1 step took 4,403 ms p50 with torch's 2 threads
and libgomp's default, 219 ms with OMP_WAIT_POLICY=PASSIVE and 156-181 ms with one thread (a scratch
loop, not a project command). `slotvla serve` and `slotvla bench` therefore default to PASSIVE; an
OMP_WAIT_POLICY or GOMP_SPINCOUNT already in the environment wins.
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


def prefer_passive_openmp() -> None:
    """Before torch is imported: OMP_WAIT_POLICY=PASSIVE unless the environment already says."""
    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"


def configure_torch(threads: int | None = None) -> int:
    """Before the policy loads, on the thread that will run it: flush denormals, set torch's
    intra-op threads (None: `usable_cores()`); returns the thread count."""
    import torch

    torch.set_flush_denormal(True)
    n = threads or usable_cores()
    torch.set_num_threads(n)
    return n
