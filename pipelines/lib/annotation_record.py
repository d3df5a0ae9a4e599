"""Is a suite's annotation on disk what its committed record says, for the pipelines' bash (run, not imported).

    python3 pipelines/lib/annotation_record.py RECORD ROOT     exit 0: ROOT holds the record's annotations

RECORD is the `--json` of the `slotvla annotate` run that finished the suite: it is written only at the
end of a run that completed, with `recorded_frames`, the frames of every complete demo in its tasks'
files at that moment. Its presence alone says nothing about ROOT on another clone (the records are in
git, the data is not), where an annotation run cut short leaves part of the demos: so the frames of
the complete demos in ROOT's files must add up to the record's. Exit 1, with what is missing, if not.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from slotvla.data.annotate import plus_path, recorded_cpu_s


def main(argv: list[str]) -> int:
    record_path, root = Path(argv[0]), argv[1]
    if not record_path.is_file():
        print(f"no {record_path}", file=sys.stderr)
        return 1
    record = json.loads(record_path.read_text())
    files = [plus_path(root, t["suite"], t["task"]) for t in record["tasks"]]
    frames = sum(recorded_cpu_s(f)[1] for f in files if f.exists())
    if frames < record["recorded_frames"]:
        print(f"{root} holds {frames} annotated frames of the {record['recorded_frames']} that {record_path} "
              f"recorded", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
