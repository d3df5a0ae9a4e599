"""Where a long job's summary goes (`--json FILE`), so that a resumed run that finds everything done
keeps the record of the run that did the work instead of overwriting it with zeros."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path


def write_run_summary(dest: str | None, summary: dict, did_work: bool) -> None:
    """Print the summary as one JSON line (`dest` "-"), or write it to the file `dest`. A run that did
    no work (every demo or frame already on disk) leaves an existing file as it is: that file holds
    the figures of the runs that made the data, which a re-run to check completeness must not erase."""
    if not dest:
        return
    text = json.dumps(summary)
    if dest == "-":
        print(text)
        return
    path = Path(dest)
    if not did_work and path.is_file():
        print(f"nothing new to record: {path} keeps the summary of the run that made this data", file=sys.stderr)
        return
    write_whole(path, text + "\n")  # the pipelines read its presence as "finished"


def write_whole(path: Path, text: str) -> None:
    """Write `text` to `path` whole or not at all (a temporary file beside it, then renamed)."""
    tmp = path.with_name(f"{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
