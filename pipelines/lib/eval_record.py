"""How far an evaluation folder is, for the pipelines' bash (run, not imported).

    python3 pipelines/lib/eval_record.py FOLDER TRIALS                  one line, always exit 0
    python3 pipelines/lib/eval_record.py --finished FOLDER TRIALS CKPT  exit 0: nothing left to run for CKPT

Counted from the folder's `episodes.jsonl` as `slotvla eval` resumes it (the latest record of each
task and trial; an error with a retry left is not finished), not from `summary.json`, which is written
only at the end of a run and so lags one cut short. The planned count is the summary's tasks times
TRIALS (10 tasks, as every LIBERO suite has, before a first summary exists).

`--finished` is what lets `main_table.sh eval` pass over a finished evaluation without serving its
checkpoint again (which would rewrite the folder's committed server log and add a server start to its
cost): every planned episode finished, a complete summary of just those episodes, and that summary
names the digest of CKPT's weights as those it served. Anything else (part-done, no summary or an
older one, other weights, no checkpoint) exits 1 and the evaluation runs, where `slotvla eval`
resumes it or refuses it, saying what differs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from slotvla_eval.results import final_records, is_finished, read_jsonl

LIBERO_TASKS = 10


def progress(folder: Path, trials: int) -> tuple[int, list[dict]] | None:
    """(planned episodes, the finished ones' final records), or None before a first episode."""
    episodes = folder / "episodes.jsonl"
    if not episodes.is_file():
        return None
    summary = folder / "summary.json"
    tasks = len(json.loads(summary.read_text())["per_task"]) if summary.is_file() else LIBERO_TASKS
    finals = [r for r in final_records(read_jsonl(episodes)).values() if r["trial"] < trials]
    return tasks * trials, [r for r in finals if is_finished(r)]


def describe(folder: Path, trials: int) -> str:
    counted = progress(folder, trials)
    if counted is None:
        return "to evaluate by 'eval'"
    planned, finished = counted
    errors = sum(r.get("error") is not None for r in finished)
    successes = sum(bool(r.get("success")) for r in finished if r.get("error") is None)
    state = "done" if len(finished) >= planned else "to finish by 'eval'"
    rate = f"{successes / (len(finished) - errors):.3f}" if len(finished) > errors else "-"
    return f"{state}: {len(finished)} of {planned} episodes, {errors} errors, success {rate}"


def finished_for(folder: Path, trials: int, checkpoint: Path) -> bool:
    """Has `folder` every planned episode finished, in a summary of `checkpoint`'s weights?"""
    from slotvla.checkpoint import WEIGHTS_FILE, file_digest

    counted = progress(folder, trials)
    summary, weights = folder / "summary.json", checkpoint / WEIGHTS_FILE
    if counted is None or len(counted[1]) < counted[0] or not summary.is_file() or not weights.is_file():
        return False
    planned, finished = counted
    s = json.loads(summary.read_text())
    # the summary of this log, whole: a run stopped after its last episode was logged but before it wrote
    # the summary left an older one, which a resume rewrites (with the stopped chunk's cost)
    if not (s.get("complete") and s.get("planned_episodes") == planned and s["overall"]["episodes"] == len(finished)):
        return False
    return s.get("policy", {}).get("checkpoint_digest") == file_digest(weights)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--finished"]:
        folder, trials, checkpoint = Path(argv[1]), int(argv[2]), Path(argv[3])
        try:
            return 0 if finished_for(folder, trials, checkpoint) else 1
        except Exception as e:  # a torn or foreign file: evaluate, and let `slotvla eval` say what is wrong
            print(f"eval_record: {folder}: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
    folder, trials = Path(argv[0]), int(argv[1])
    try:
        print(describe(folder, trials))
    except Exception as e:  # a torn or foreign file: say so on the status line, do not stop the script
        print(f"unreadable {folder}: {type(e).__name__}: {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
