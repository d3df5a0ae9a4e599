"""What a long job costs on a shared machine: CPU seconds, not wall time (which also counts the neighbours)."""

from __future__ import annotations

import os
import resource


def children_cpu_s() -> float:
    """User + system CPU seconds of this process's children that have been waited for: a pool's
    workers once it is joined, the cost free of other load."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def process_cpu_s() -> float:
    """User + system CPU seconds of this process's threads and of its children that have been waited
    for (pool workers, data-loader workers, spawned evaluation workers once joined)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime + children_cpu_s()


def pid_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of another live process (all its threads), from /proc; None where
    that cannot be read (not Linux, or the process is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the command name may hold spaces and parentheses
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime in clock ticks


def cpu_hours(cpu_s: float) -> str:
    """A job's cost as model cards and evaluation summaries show it: "1.23 CPU hours"."""
    return f"{cpu_s / 3600:.2f} CPU hours"
