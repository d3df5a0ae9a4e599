"""Start `slotvla serve` in a child process and wait until it is SERVING; stop it on the way out.

    from slotvla_server.spawn import spawned_server

    with spawned_server("checkpoints/slotvla-orc-tiny", "--torch-threads", "1") as server:
        client = PolicyClient(server.target)   # 127.0.0.1:<the port it bound>
        ...
    # here the server got SIGTERM (a graceful drain) and has exited; killed if it took over stop_timeout_s

The server writes its ready file (`--ready-file`, `slotvla_server.commands.serve.ready_record`) once its
health service says SERVING, so waiting for that file is waiting for SERVING. A server that exits first,
or is not SERVING within `timeout_s`, raises `ServerStartError` naming the checkpoint, with the last lines
of the server's log. `spawned(module, ...)` is the same for any program run as `python -m MODULE ARGS
--ready-file F` that writes F (JSON with at least `port` and `pid`) once it serves.

Imports only the standard library: the evaluator and the benchmarks use it without the server's deps.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

LOG_TAIL_LINES = 40


class ServerStartError(RuntimeError):
    """The child exited, or was not serving in time, before it wrote its ready file."""


@dataclass(frozen=True)
class Spawned:
    """A child server that is serving: where to reach it and what its ready file said."""

    target: str  # 127.0.0.1:PORT (the child listens on loopback or on every address)
    port: int
    pid: int
    metrics_port: int | None  # None: the program has no metrics server, or it is off (--metrics-port -1)
    ready: dict  # the ready file's JSON as the child wrote it
    log_path: Path  # the child's stdout and stderr
    process: subprocess.Popen  # to signal it yourself (it is stopped on exit in any case)


def _log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _preexec(cpus: tuple[int, ...] | None):
    """In the child between fork and exec (Linux): SIGTERM when the parent dies, so a killed run leaves
    no server behind (Linux sends it when the thread that started the child ends: enter the context
    manager on a thread that outlives its block); and, with `cpus`, its one thread (so the program it
    runs) pinned to those cores."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    import os
    import signal

    try:  # looked up here, in the parent: the child only calls it
        prctl = ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        prctl = None  # without it the context manager still stops the child on a normal exit

    def preexec() -> None:
        if prctl is not None:
            prctl(1, int(signal.SIGTERM))  # 1 = PR_SET_PDEATHSIG
        if cpus is not None:
            os.sched_setaffinity(0, cpus)

    return preexec


def _stop(proc: subprocess.Popen, timeout_s: float) -> None:
    """SIGTERM and wait; SIGKILL if it has not exited after `timeout_s`."""
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def spawned(
    module: str,
    *args: str,
    name: str | None = None,
    timeout_s: float = 180.0,
    log_path: str | Path | None = None,
    cpus: tuple[int, ...] | None = None,
    env: Mapping[str, str] | None = None,
    stop_timeout_s: float = 60.0,
) -> Iterator[Spawned]:
    """`python -m MODULE ARGS --ready-file F` in a child process, yielded once it wrote F.

    `name`: how errors call it (default `python -m MODULE`); `log_path`: where its stdout and stderr go
    (default: a file in a temporary folder, removed on exit); `cpus`: the cores it runs on (Linux; None:
    those of this process); `env`: its environment (None: this process's).
    """
    name = name or f"python -m {module}"
    with tempfile.TemporaryDirectory(prefix="slotvla-spawn-") as tmp:
        ready_file = Path(tmp) / "ready.json"
        log_path = Path(log_path) if log_path is not None else Path(tmp) / "server.log"
        cmd = [sys.executable, "-m", module, *args, "--ready-file", str(ready_file)]
        with open(log_path, "w") as log:
            proc = subprocess.Popen(
                cmd,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=None if env is None else dict(env),
                preexec_fn=_preexec(cpus),  # starts no thread, takes no lock
            )
        try:
            deadline = time.monotonic() + timeout_s
            while not ready_file.exists():
                if proc.poll() is not None:
                    raise ServerStartError(
                        f"{name} exited with code {proc.returncode} before it was serving; "
                        f"the last lines of its log ({log_path}):\n{_log_tail(log_path)}"
                    )
                if time.monotonic() > deadline:
                    raise ServerStartError(
                        f"{name} was not serving after {timeout_s:g} s; "
                        f"the last lines of its log ({log_path}):\n{_log_tail(log_path)}"
                    )
                time.sleep(0.1)
            ready = json.loads(ready_file.read_text())  # written atomically (os.replace)
            metrics_port = ready.get("metrics_port")
            yield Spawned(
                target=f"127.0.0.1:{ready['port']}",
                port=int(ready["port"]),
                pid=int(ready["pid"]),
                metrics_port=None if metrics_port is None else int(metrics_port),
                ready=ready,
                log_path=log_path,
                process=proc,
            )
        finally:
            _stop(proc, stop_timeout_s)


@contextlib.contextmanager
def spawned_server(
    checkpoint: str | Path,
    *flags: str,
    host: str = "127.0.0.1",
    port: int = 0,
    metrics_port: int = 0,
    **kwargs,
) -> Iterator[Spawned]:
    """`slotvla serve --checkpoint CHECKPOINT --host HOST --port PORT --metrics-port M FLAGS` until SERVING.

    Free ports by default (0), on loopback; `metrics_port=-1` turns the metrics server off. `flags` are
    any other `slotvla serve` flags; `kwargs` go to `spawned` (timeout_s, log_path, cpus, env,
    stop_timeout_s).
    """
    args = ["serve", "--checkpoint", str(checkpoint), "--host", host, "--port", str(port)]
    args += ["--metrics-port", str(metrics_port), *flags]
    with spawned("slotvla.cli", *args, name=f"slotvla serve --checkpoint {checkpoint}", **kwargs) as server:
        yield server
