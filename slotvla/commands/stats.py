"""`slotvla stats DIR|FILE`: the paper's Table "Statistics of LIBERO+" for a folder of LIBERO+ files, or
from the statistics file an earlier `--json` wrote, with the paper's figures beside ours."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

HELP = "the paper's LIBERO+ statistics table (tasks, layouts, objects, frames, boxes) for a folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR|FILE",
                   help="folder of SUITE/TASK.hdf5 files written by `slotvla annotate`, or a statistics file "
                   "written by --json (e.g. datasets/libero_plus_stats.json)")
    p.add_argument("--no-paper", action="store_true", help="our columns only, without the paper's beside them")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="print one JSON object (or write FILE)")


def run(args: argparse.Namespace) -> int:
    from slotvla.data.stats import format_table, read_stats_file, suite_stats

    source = Path(args.dir)
    if source.is_file():
        try:
            stats = read_stats_file(source)
        except ValueError as e:
            print(f"stats: {e}", file=sys.stderr)
            return 2
    elif source.is_dir():
        with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints while the BDDL files are read
            stats = suite_stats(source)
    else:
        print(f"stats: {args.dir} is neither a folder nor a statistics file", file=sys.stderr)
        return 2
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
        print(format_table(stats, paper=not args.no_paper))
    return 0
