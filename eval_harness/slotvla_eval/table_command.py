"""`slotvla eval-table`: the paper's results table with one column per evaluated run.

    slotvla eval-table runs/eval-orc runs/eval-oc --labels ORC,OC

Reads each folder's `summary.json` (written by `slotvla eval`) and prints one Markdown table:
Average, No. Token, then Task 1-N in the paper's numbering, and a line per run with its budget.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "print the paper's results table with one column per `slotvla eval` results folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="results folders of `slotvla eval` (each holds summary.json)")
    p.add_argument("--labels", default=None, help="comma-separated column names (default: each run's policy label)")


def run(args: argparse.Namespace) -> int:
    from slotvla_eval.summary import comparison_markdown

    summaries = []
    for folder in args.runs:
        path = Path(folder) / "summary.json"
        if not path.is_file():
            print(f"error: {path} does not exist; expected a folder written by `slotvla eval --out`", file=sys.stderr)
            return 2
        summaries.append(json.loads(path.read_text()))
    labels = args.labels.split(",") if args.labels else None
    try:
        print(comparison_markdown(summaries, labels), end="")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
