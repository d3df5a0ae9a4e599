"""SIGTERM as an exception, so that an evaluation stopped from outside still records what it spent.

`timeout`, a cluster's scheduler or a supervisor ends a job with SIGTERM, and `timeout` sends it to the
whole process group: the evaluator, its workers, the main job and its server at once. SIGTERM's
default action ends a Python process on the spot, with no `finally` run, so a chunk of an evaluation
cut short that way left no line in `runs.jsonl` (its time, CPU seconds and env steps) and the main job
no server CPU in `server_cpu.json`: the cost of every evaluation run in chunks was under-counted.

Inside `sigterm_raises()`, the first SIGTERM raises `Terminated` (a SystemExit, exit status 143) in the
main thread, where the `finally` blocks stop the workers and write the records; later ones are ignored
from then on, so that a second signal cannot cut that cleanup short. The episodes themselves were never at risk:
each is appended to `episodes.jsonl` whole as it ends.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator


class Terminated(SystemExit):
    """The process got SIGTERM inside `sigterm_raises()`."""

    def __init__(self) -> None:
        super().__init__(128 + signal.SIGTERM)


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Turn the first SIGTERM into `Terminated` while the block runs (main thread only). After one,
    SIGTERM stays ignored past the block too: the process is on its way out, and a second signal (a
    parent passing the first on) must not end it before its last records are written."""
    got = False

    def on_sigterm(signum, frame) -> None:
        nonlocal got
        got = True
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the cleanup the exception starts runs to its end
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        if not got:
            signal.signal(signal.SIGTERM, previous)
