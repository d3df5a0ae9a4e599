"""Update the main table's LIBERO+ statistics record with the suites just made (run, not imported).

    python3 pipelines/lib/stats_record.py RECORD ROOT SUITE...

ROOT holds the suites whose data this machine has; other suites' data may live only on the machine
that made it (the data is not in git, the record is). So the suites named are counted from ROOT
(`slotvla.data.stats.suite_stats`) and written into RECORD, and every other suite RECORD holds is
kept as it was recorded. Exit 1, naming it, if a suite named has no complete demo under ROOT.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

from slotvla.data.stats import PAPER, read_stats_file, suite_stats


def main(argv: list[str]) -> int:
    record, root, suites = Path(argv[0]), argv[1], argv[2:]
    with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints while the BDDL files are read
        counted = suite_stats(root)
    missing = [s for s in suites if s not in counted]
    if missing:
        print(f"{root} holds no complete LIBERO+ demo of {', '.join(missing)}", file=sys.stderr)
        return 1
    stats = read_stats_file(record) if record.exists() else {}
    stats.update({s: counted[s] for s in suites})
    order = list(PAPER)  # the paper's column order, then any other suite
    ordered = dict(sorted(stats.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
    record.write_text(json.dumps(ordered) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
