"""How far an evaluation folder is, for the pipelines' bash (run, not imported): one line, always exit 0.

    python3 pipelines/lib/eval_record.py FOLDER TRIALS

Counted from the folder's `episodes.jsonl` as `slotvla eval` resumes it (the latest record of each
task and trial; an error with a retry left is not finished), not from `summary.json`, which is written
only at the end of a run and so lags one cut short. The planned count is the summary's tasks times
TRIALS (10 tasks, as every LIBERO suite has, before a first summary exists).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from slotvla_eval.results import final_records, is_finished, read_jsonl

LIBERO_TASKS = 10


def describe(folder: Path, trials: int) -> str:
    episodes = folder / "episodes.jsonl"
    if not episodes.is_file():
        return "to evaluate by 'eval'"
    summary = folder / "summary.json"
    tasks = len(json.loads(summary.read_text())["per_task"]) if summary.is_file() else LIBERO_TASKS
    planned = tasks * trials
    finals = [r for r in final_records(read_jsonl(episodes)).values() if r["trial"] < trials]
    finished = [r for r in finals if is_finished(r)]
    errors = sum(r.get("error") is not None for r in finished)
    successes = sum(bool(r.get("success")) for r in finished if r.get("error") is None)
    state = "done" if len(finished) >= planned else "to finish by 'eval'"
    rate = f"{successes / (len(finished) - errors):.3f}" if len(finished) > errors else "-"
    return f"{state}: {len(finished)} of {planned} episodes, {errors} errors, success {rate}"


def main(argv: list[str]) -> int:
    folder, trials = Path(argv[0]), int(argv[1])
    try:
        print(describe(folder, trials))
    except Exception as e:  # a torn or foreign file: say so on the status line, do not stop the script
        print(f"unreadable {folder}: {type(e).__name__}: {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
