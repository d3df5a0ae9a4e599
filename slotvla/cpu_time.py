"""What a long job costs on a shared machine: CPU seconds, not wall time (which also counts the neighbours)."""

from __future__ import annotations

import resource


def process_cpu_s() -> float:
    """User + system CPU seconds of this process's threads and of its children that have been waited
    for (pool workers, data-loader workers, spawned evaluation workers once joined)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime
