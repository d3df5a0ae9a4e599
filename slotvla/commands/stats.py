"""`slotvla stats DIR`: the paper's Table "Statistics of LIBERO+" for a folder of LIBERO+ files."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

HELP = "the paper's LIBERO+ statistics table (tasks, layouts, objects, frames, boxes) for a folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="folder of SUITE/TASK.hdf5 files written by `slotvla annotate`")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="print one JSON object (or write FILE)")


def run(args: argparse.Namespace) -> int:
    from slotvla.data.stats import format_table, suite_stats

    if not Path(args.dir).is_dir():
        print(f"stats: {args.dir} is not a folder", file=sys.stderr)
        return 2
    with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints while the BDDL files are read
        stats = suite_stats(args.dir)
    if not stats:
        print(f"stats: no LIBERO+ files (SUITE/TASK.hdf5) under {args.dir}", file=sys.stderr)
        return 2
    if args.json:
        text = json.dumps(stats)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    else:
        print(format_table(stats))
    return 0
