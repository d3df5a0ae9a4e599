"""The progress bar on stderr: episodes done, success so far, env steps per second."""

from __future__ import annotations

import sys
import time


class Progress:
    """tqdm bar (stderr) fed with finished episode records; silent when disabled."""

    def __init__(self, total: int, done: int, enabled: bool = True, desc: str = "eval"):
        self.t0 = time.perf_counter()
        self.env_steps = 0
        self.successes = 0
        self.finished = 0
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc=desc, unit="ep", file=sys.stderr,
                            dynamic_ncols=True, smoothing=0.1)

    def update(self, record: dict, final: bool) -> None:
        """Count a record's env steps; advance the bar if it is the one that counts for its episode."""
        self.env_steps += int(record.get("env_steps", 0))
        if final:
            self.finished += 1
            self.successes += bool(record.get("success"))
        if self.bar is not None:
            rate = self.env_steps / max(1e-9, time.perf_counter() - self.t0)
            ok = self.successes / self.finished if self.finished else 0.0
            self.bar.set_postfix_str(f"success {ok:.2f}, {rate:.1f} steps/s", refresh=False)
            self.bar.update(1 if final else 0)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
