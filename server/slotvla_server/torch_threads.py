"""How many threads torch gets in `slotvla serve`, and the per-thread CPU state set before it starts.

Default: one per core this process may use, the affinity mask (`taskset`, `docker --cpuset-cpus`)
capped by a cgroup CPU quota (`docker --cpus`), which torch's own default does not read.

The CPU's flush-denormals-to-zero flags are per thread, and torch's OpenMP workers copy them from the
thread that starts them, at their first parallel region: set on the model's thread after that, they
reach the calling thread only, and the workers' share of every step runs on denormal floats, several
times slower on x86 (the trained tiny ORC has such activations). So they are set before any torch work.

How many threads per step, measured: on this project's 2-core VM with PASSIVE, two threads were
slower than one at every batch size, because every parallel region wakes the sleeping teammate
through the hypervisor; `slotvla serve` logged "b1t1 34.9 ms, b1t2 46.1 ms, b16t1 133.6 ms, b16t2
153.7 ms" at start-up (one and two threads at batch 1 and 16). On a machine with idle cores to spare
a team pays off for large batches. So, unless `--torch-threads` says, the server times a warm step
with one thread and with all usable cores at batch 1 and at max_batch during its warm-up, and steps
each batch size with the faster (`ThreadPlan`). More threads must be at least 10% faster to be
chosen: a team that barely helps on an idle machine costs the most once the machine gets busy.

A team only pays while its cores are free. Measured in-process on this project's 2-core VM while one
simulator ran beside it, two threads were 17-34% slower than one at every batch size from 1 to 16
(b16: 140.2 ms with one thread, 168.8 ms with two), where on the idle machine two were 20% faster at
batch 16; and in `slotvla eval-bench` the team's second thread also takes its core from a simulator
worker. So the plan's team is a ceiling: before each step, `ThreadPlan.apply` counts the cores that
other processes kept busy lately (`OtherLoad`, from /proc/stat, sampled at most twice a second) and
runs with no more threads than the cores left free, rounded, and at least one.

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
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from slotvla.cores import affinity, usable_cores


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


# More threads are chosen only when at least this much faster (see the module docstring).
MORE_THREADS_MIN_GAIN = 0.10

PROC_STAT = Path("/proc/stat")


class OtherLoad:
    """How many of this process's cores other processes kept busy lately, from /proc/stat's per-CPU
    counters minus this process's own CPU time (all its threads: the model's team, gRPC's, the loop's).

    Sampled at most once per `interval_s`: `busy_cores()` returns the figure of the last complete
    interval. Where it cannot be known it is 0.0 (no /proc/stat, or a CPU quota smaller than the
    affinity mask, since then the host's other tenants share those CPUs under their own quotas).
    """

    def __init__(
        self,
        cpus: set[int] | None = None,
        interval_s: float = 0.5,
        stat: Path = PROC_STAT,
        clock: Callable[[], float] = time.monotonic,
        own_cpu_s: Callable[[], float] = time.process_time,
    ):
        self.cpus = cpus if cpus is not None else affinity()
        self.interval_s = interval_s
        self.stat = stat
        self._clock, self._own_cpu_s = clock, own_cpu_s
        self._tick_s = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01
        self._busy = 0.0
        self._last = self._sample()

    def busy_cores(self) -> float:
        """Cores' worth of CPU time other processes used over the last interval (>= 0)."""
        if self._last is not None and self._clock() - self._last[0] < self.interval_s:
            return self._busy  # called before every batched step: /proc/stat is read once per interval
        now = self._sample()
        if now is None:
            return self._busy
        if self._last is not None:
            machine = (now[1] - self._last[1]) * self._tick_s
            own = now[2] - self._last[2]
            self._busy = max(0.0, (machine - own) / (now[0] - self._last[0]))
        self._last = now
        return self._busy

    def _sample(self) -> tuple[float, int, float] | None:
        """(clock, busy ticks of our CPUs, own CPU seconds), or None where /proc/stat is unreadable."""
        try:
            lines = self.stat.read_text().splitlines()
        except OSError:
            return None
        ticks = 0
        for line in lines:
            name, _, rest = line.partition(" ")
            if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in self.cpus:
                # user nice system idle iowait irq softirq steal ...: idle, iowait and steal are no one's work
                f = [int(x) for x in rest.split()]
                ticks += f[0] + f[1] + f[2] + f[5] + f[6]
        return self._clock(), ticks, self._own_cpu_s()


def load_of_others(cores: int) -> OtherLoad | None:
    """An `OtherLoad` over this process's CPUs, or None where the CPUs are not this process's to count:
    a CPU quota (`docker --cpus`) below the affinity mask means the host's other tenants share them."""
    cpus = affinity()
    if cores < len(cpus) or not PROC_STAT.is_file():
        return None
    return OtherLoad(cpus)


@dataclass
class ThreadPlan:
    """torch intra-op threads for a model step: `lone` for a batch of one, `batch` for more rows."""

    lone: int
    batch: int
    measured_ms: dict[str, float] = field(default_factory=dict)  # "b{rows}t{threads}" -> fastest step ms
    others: OtherLoad | None = None  # when set, a team never outnumbers the cores other processes leave free
    cores: int = 1  # the cores this process may use (what `others` is subtracted from)
    _current: int | None = None

    @classmethod
    def fixed(cls, threads: int) -> ThreadPlan:
        """The same count for every step (`--torch-threads N`, or one usable core)."""
        return cls(threads, threads)

    def apply(self, rows: int) -> int:
        """Before a step of `rows` rows, on the thread that runs it: set torch's thread count; returns it."""
        threads = self.lone if rows == 1 else self.batch
        if threads > 1 and self.others is not None:
            free = self.cores - self.others.busy_cores()
            threads = max(1, min(threads, math.floor(free + 0.5)))
        if threads != self._current:
            import torch

            torch.set_num_threads(threads)
            self._current = threads
        return threads

    def describe(self) -> str:
        """One line for the log, with the timings it was chosen from."""
        timings = ", ".join(f"{k} {v:.1f} ms" for k, v in self.measured_ms.items())
        text = f"{self.lone} for a lone step, {self.batch} for a batch"
        if self.others is not None and max(self.lone, self.batch) > 1:
            text += ", fewer while other processes keep cores busy"
        return text + (f" (measured: {timings})" if timings else "")


def zero_input_step(policy, state) -> Callable[[int], None]:
    """`step(rows)`: one model step of `rows` copies of `state` on all-zero images and proprio, for
    `measure_thread_plan` to time."""
    import numpy as np

    spec = policy.spec

    def step(rows: int) -> None:
        images = np.zeros((rows, len(spec.cameras), spec.image_size, spec.image_size, 3), np.uint8)
        policy.step([state] * rows, images, np.zeros((rows, spec.proprio_dim), np.float32))

    return step


def measure_thread_plan(step: Callable[[int], None], cores: int, max_batch: int, repeats: int = 5) -> ThreadPlan:
    """Time `step(rows)` (one warm model step of `rows` rows) with 1 and `cores` threads, interleaved,
    at batch 1 and `max_batch`; per size, keep `cores` only if its fastest step is at least
    MORE_THREADS_MIN_GAIN faster than one thread's.

    The fastest, not the median: on this project's 2-core VM, idle or not, a step now and then runs at
    half speed for a stretch of several steps (a served lone step went 31 ms, then 63-64 ms for five
    in a row, with no other process running and no steal time), so three interleaved repeats' medians
    chose two threads for a batch on one start (b16: 107.8 vs 130.7 ms) and one thread on the next
    (138.2 vs 127.5 ms). Such stretches only ever slow a step down, so each count's fastest step is
    what it can do."""
    import torch

    if cores <= 1:
        return ThreadPlan.fixed(1)
    times: dict[tuple[int, int], list[float]] = {}
    for rows in sorted({1, max_batch}):
        for _ in range(repeats):
            for threads in (1, cores):
                torch.set_num_threads(threads)
                t0 = time.perf_counter()
                step(rows)
                times.setdefault((rows, threads), []).append((time.perf_counter() - t0) * 1e3)
    fastest = {key: min(v) for key, v in times.items()}

    def best(rows: int) -> int:
        return cores if fastest[(rows, cores)] <= (1 - MORE_THREADS_MIN_GAIN) * fastest[(rows, 1)] else 1

    plan = ThreadPlan(best(1), best(max_batch), {f"b{r}t{t}": ms for (r, t), ms in fastest.items()})
    if max(plan.lone, plan.batch) > 1:
        plan.others, plan.cores = load_of_others(cores), cores
    plan.apply(1)
    return plan
