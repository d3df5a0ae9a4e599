"""slotvla.cpu_time reads what a process has cost in CPU seconds."""

from __future__ import annotations

import subprocess
import sys

from slotvla.cpu_time import pid_cpu_s


def test_another_process_is_charged_for_its_busy_loop_and_a_gone_one_reads_none():
    # The child spins for 0.3 CPU seconds, then waits on stdin so it is still alive to be read.
    code = "import sys, time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\n" \
           "print('done', flush=True)\nsys.stdin.readline()"
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "done"
        spent = pid_cpu_s(child.pid)
        assert spent is not None and 0.3 <= spent < 5.0
    finally:
        child.communicate("\n", timeout=10)
    assert pid_cpu_s(child.pid) is None
