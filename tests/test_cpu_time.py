"""slotvla.cpu_time reads what a process has cost in CPU seconds."""

from __future__ import annotations

import os
import subprocess
import sys

from slotvla.cpu_time import pid_cpu_s

# Spins in user space on the main thread and makes system calls on a second one, then reports its own
# user + system CPU seconds and waits, alive, to be read from outside.
CHILD = """
import os, sys, threading, time
def syscalls():
    t = time.thread_time()
    while time.thread_time() - t < 0.2:
        os.stat(".")
worker = threading.Thread(target=syscalls)
worker.start()
t = time.thread_time()
while time.thread_time() - t < 0.3:
    pass
worker.join()
own = os.times()
print(own.user + own.system, flush=True)
sys.stdin.readline()
"""


def test_another_process_is_charged_for_all_its_threads_user_and_system_time(tmp_path):
    # A command name with a space and parentheses: /proc/PID/stat shows it inside its own parentheses.
    exe = tmp_path / "py ) (x"
    exe.symlink_to(sys.executable)
    child = subprocess.Popen([str(exe), "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        own = float(child.stdout.readline())
        read = pid_cpu_s(child.pid)
        assert own >= 0.4 and read is not None and abs(read - own) < 0.05
    finally:
        child.communicate("\n", timeout=10)


def test_a_process_that_is_gone_reads_none():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=10)
    assert pid_cpu_s(child.pid) is None
    assert pid_cpu_s(os.getpid()) is not None
