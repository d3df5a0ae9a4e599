"""What a checkpoint folder's training.json says, for the pipelines' bash (run, not imported).

    python3 pipelines/lib/training_record.py finished-on CKPT STAGE DATA [STEPS BATCH WINDOW]
                                                                           exit 0: its last stage run finished on
                                                                           --data DATA (with that budget); 10: not
                                                                           finished (train it); 3: finished on other
                                                                           data, another budget or from an --init
                                                                           trained again since; else an error
    python3 pipelines/lib/training_record.py data CKPT STAGE               print the last finished run's --data
    python3 pipelines/lib/training_record.py budget CKPT STAGE             print its steps batch window lr and
                                                                           stage-1 objective flags (0 where absent)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

# finished-on's "not finished": not 1, which is also what a crash (an unreadable record) exits with
TO_TRAIN = 10


def stage_runs(ckpt: str, stage: int) -> list[dict]:
    """Every recorded run of `stage` in checkpoint folder `ckpt`, oldest first ([] without training.json)."""
    path = Path(ckpt) / "training.json"
    runs = json.loads(path.read_text()) if path.is_file() else []
    runs = runs if isinstance(runs, list) else runs.get("runs", [])
    return [r for r in runs if r.get("stage") == stage]


def last_finished(ckpt: str, stage: int, why: str) -> dict:
    """The last finished run of `stage`; exits with a message naming `why` it was needed if there is none."""
    done = [r for r in stage_runs(ckpt, stage) if r.get("finished")]
    if not done:
        sys.exit(f"{Path(ckpt) / 'training.json'}: no finished stage-{stage} run; {why}")
    return done[-1]


def main(argv: list[str]) -> int:
    what, ckpt, stage = argv[0], argv[1], int(argv[2])
    if what == "finished-on":
        if len(argv) not in (4, 7):
            sys.exit(f"training_record.py finished-on: {len(argv) - 1} arguments; expected CKPT STAGE DATA "
                     "[STEPS BATCH WINDOW]")
        runs = stage_runs(ckpt, stage)
        if not (runs and runs[-1].get("finished")):
            return TO_TRAIN
        last = runs[-1]
        if last.get("data") != argv[3]:
            print(f"{ckpt} was trained on --data {last.get('data')}, this pipeline trains on --data "
                  f"{argv[3]}: move the checkpoint away (git mv) to train it again, or give the pipeline "
                  "the data it read (NOISY_PER_TASK, S1_DATA)",
                  file=sys.stderr)
            return 3
        # a stage 2 built on an --init that was trained again since would mix two stage 1s in one table
        init, init_digest = last.get("init"), last.get("init_digest")
        if init and init_digest:  # (records written before runs kept the digest are not checked)
            from slotvla.checkpoint import WEIGHTS_FILE, file_digest

            weights = Path(init) / WEIGHTS_FILE
            now = file_digest(weights) if weights.is_file() else "no weights"
            if now != init_digest:
                print(f"{ckpt} was trained from {init} holding weights {init_digest}, which now holds {now}: "
                      "move the checkpoint away (git mv) to train it again on it",
                      file=sys.stderr)  # fmt: skip
                return 3
        # a run of another budget would sit in a table whose variants share one (and a longer --steps
        # on a finished folder resumes it under another LR schedule, not a run of that budget)
        if len(argv) == 7:
            try:
                want = [int(v) for v in argv[4:7]]
            except ValueError:
                sys.exit(f"training_record.py finished-on: STEPS BATCH WINDOW are {argv[4:7]}; expected integers")
            had = [last.get(k) for k in ("steps", "batch_size", "window")]
            if had != want:
                print(f"{ckpt} was trained for {had[0]} steps of batch {had[1]} x window {had[2]}, this "
                      f"pipeline trains stage {stage} for {want[0]} steps of batch {want[1]} x window {want[2]}: "
                      "move the checkpoint away (git mv) to train it again, or give the pipeline its budget "
                      "(main_table.sh: S1_STEPS, S2_STEPS, BATCH, WINDOW; ablations.sh takes the main "
                      "checkpoints' budget)",
                      file=sys.stderr)
                return 3
        return 0
    if what == "data":
        print(last_finished(ckpt, stage, "no training data to take from it")["data"])
        return 0
    if what == "budget":
        r = last_finished(ckpt, stage, "train the main table's L-Goal models first "
                                       "(SUITES=libero_goal bash pipelines/main_table.sh train)")
        o = r.get("objective") or {}
        print(r["steps"], r["batch_size"], r["window"], r["lr"],
              *(o.get(k, 0.0) for k in ("relevance_rank", "match_objectness", "match_relevance")))
        return 0
    sys.exit(f"training_record.py: unknown query {what!r}; expected finished-on, data or budget")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
