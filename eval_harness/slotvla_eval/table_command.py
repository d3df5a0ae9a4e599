"""`slotvla eval-table`: the paper's results table with one column per evaluated run.

    slotvla eval-table runs/eval-orc runs/eval-oc --labels ORC,OC
    slotvla eval-table --layout main results/*/        # the paper's main table, one per suite
    slotvla eval-table --layout ablations runs/*/eval-*  # its three L-Goal ablation tables

Reads each folder's `summary.json` (written by `slotvla eval`) and prints one Markdown table:
Average, No. Token, then Task 1-N in the paper's numbering, and a line per run with its budget.
`--trials 10:20` tables only trials 10-19 of each run, recomputed from its `episodes.jsonl` (e.g. the
trials whose initial states no training demo started from). `--layout main` prints the paper's main
table instead: one table per suite, our dense / OC / ORC runs beside the paper's figures
(`slotvla_eval.paper_table`), with tokens and GMACs per step from each run's ModelInfo.
`--layout filter | tokens | temporal` prints one of the paper's L-Goal ablation tables (slot filter
off / on, 4 / 8 / 16 object tokens, slot carryover off / on), `--layout ablations` all three; each
run's column comes from the slots, filter and carryover its summary records, and runs that belong in
none of the asked tables are left out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from slotvla_eval.paper_table import ABLATION_LAYOUTS

HELP = "print the paper's results table with one column per `slotvla eval` results folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="results folders of `slotvla eval` (each holds summary.json)")
    p.add_argument("--labels", default=None, help="comma-separated column names (default: each run's policy label)")
    p.add_argument("--trials", default=None, metavar="A:B", help="only trials A..B-1 of each run (default: all)")
    p.add_argument("--layout", choices=("runs", "main", *ABLATION_LAYOUTS), default="runs",
                   help="runs: one column per run (one suite); main: the paper's main table, one per suite, "
                   "our dense/OC/ORC beside the paper's columns; filter, tokens, temporal: one of its L-Goal "
                   "ablation tables; ablations: all three")


def parse_trial_range(text: str) -> tuple[int, int]:
    """'10:20' -> (10, 20); raises ValueError saying what was expected."""
    parts = text.split(":")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts) or int(parts[0]) >= int(parts[1]):
        raise ValueError(f"--trials {text!r}: expected A:B with integers 0 <= A < B, e.g. 10:20")
    return int(parts[0]), int(parts[1])


def restrict_to_trials(folder: Path, summary: dict, lo: int, hi: int) -> dict:
    """The folder's summary recomputed over its final records of trials lo..hi-1 only."""
    from slotvla_eval.results import EPISODES, final_records, read_jsonl
    from slotvla_eval.summary import build_summary

    finals = [r for r in final_records(read_jsonl(folder / EPISODES)).values() if lo <= r["trial"] < hi]
    tasks = [{"task": name, "task_num": t["task_num"], "instruction": t["instruction"]}
             for name, t in summary["per_task"].items()]  # fmt: skip
    return build_summary(summary["suite"], tasks, finals, [], summary["policy"], planned=len(tasks) * (hi - lo))


def run(args: argparse.Namespace) -> int:
    from slotvla_eval.paper_table import ablation_tables_markdown, main_table_markdown
    from slotvla_eval.summary import comparison_markdown

    trials = None
    if args.trials:
        try:
            trials = parse_trial_range(args.trials)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    summaries = []
    for folder in args.runs:
        path = Path(folder) / "summary.json"
        if not path.is_file():
            print(f"error: {path} does not exist; expected a folder written by `slotvla eval --out`", file=sys.stderr)
            return 2
        summary = json.loads(path.read_text())
        summaries.append(summary if trials is None else restrict_to_trials(Path(folder), summary, *trials))
    labels = args.labels.split(",") if args.labels else None
    if args.layout != "runs" and labels:
        print(f"error: --labels names columns of --layout runs; --layout {args.layout} labels them by variant "
              "and setting", file=sys.stderr)
        return 2
    try:
        if args.layout == "main":
            text = main_table_markdown(summaries)
        elif args.layout in ABLATION_LAYOUTS:
            text = ablation_tables_markdown(list(zip(args.runs, summaries, strict=True)), args.layout)
        else:
            text = comparison_markdown(summaries, labels)
        print(text, end="")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
