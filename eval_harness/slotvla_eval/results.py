"""`episodes.jsonl`: one line per finished episode, appended atomically, read back to resume.

Each line is written with a single `write` on a file opened with O_APPEND and then fsync'd, so a
killed run leaves whole lines and at most one torn last line, which `open_log` cuts off. An episode
(task, trial) is finished when its latest record succeeded or failed cleanly, or when its retry also
erred; anything else is run (again) on resume, so nothing is repeated or lost.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

EPISODES = "episodes.jsonl"
RUN = "run.json"
RUNS = "runs.jsonl"


def _trim_torn_tail(path: Path) -> None:
    """Cut a last line that a killed writer left without its newline."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as f:
        data = f.read()
        if data.endswith(b"\n"):
            return
        f.truncate(data.rfind(b"\n") + 1)


def append_jsonl(path: Path, record: dict) -> None:
    """Append one JSON line atomically (one write on an O_APPEND descriptor) and make it durable."""
    line = (json.dumps(record, separators=(",", ":")) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)


def read_jsonl(path: Path) -> list[dict]:
    """Every whole record of a JSONL file (a torn last line is skipped)."""
    if not path.exists():
        return []
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            if line.endswith("\n") and line.strip():
                out.append(json.loads(line))
    return out


def final_records(records: list[dict]) -> dict[tuple[str, int], dict]:
    """The record that counts for each (task, trial): the latest one."""
    out: dict[tuple[str, int], dict] = {}
    for r in records:
        out[(r["task"], r["trial"])] = r
    return out


def is_finished(record: dict, max_attempts: int = 2) -> bool:
    """An episode is finished unless its latest record is an error that still has a retry left."""
    return record.get("error") is None or record.get("attempt", 0) + 1 >= max_attempts


class EpisodeLog:
    """The run folder's episode log: resume state on open, atomic appends after."""

    def __init__(self, out: str | os.PathLike):
        self.dir = Path(out)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / EPISODES
        _trim_torn_tail(self.path)
        self.records = read_jsonl(self.path)

    def check_run(self, identity: dict) -> None:
        """Refuse to resume into a folder written by a different run (suite, policy, seed)."""
        path = self.dir / RUN
        if path.exists():
            before = json.loads(path.read_text())
            # keys the folder's run.json lacks (written by an older version) cannot be compared
            diff = {k: (before[k], v) for k, v in identity.items() if k in before and before[k] != v}
            if diff and self.records:
                details = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
                raise ValueError(f"{self.dir} holds episodes of another run ({details}); "
                                 "use a new --out or the same settings")
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(identity, indent=2) + "\n")
        os.replace(tmp, path)

    def finals(self) -> dict[tuple[str, int], dict]:
        return final_records(self.records)

    def state(self) -> tuple[set[tuple[str, int]], dict[tuple[str, int], int]]:
        """(finished episode keys, attempts already used by unfinished ones)."""
        done, attempts = set(), {}
        for key, r in self.finals().items():
            if is_finished(r):
                done.add(key)
            else:
                attempts[key] = r.get("attempt", 0) + 1
        return done, attempts

    def append(self, record: dict) -> None:
        append_jsonl(self.path, record)
        self.records.append(record)

    def add_run(self, run: dict) -> None:
        """One line per invocation (wall time, env steps), so summaries of resumed runs add up."""
        append_jsonl(self.dir / RUNS, run)

    def runs(self) -> list[dict]:
        return read_jsonl(self.dir / RUNS)
