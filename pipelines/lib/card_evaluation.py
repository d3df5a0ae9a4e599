"""Write a checkpoint's evaluation into its card, for the pipelines' bash (run, not imported).

    python3 pipelines/lib/card_evaluation.py CKPT EVAL_DIR "EVAL COMMAND"

Replaces what follows the card's evaluation marker (`slotvla.train.card.EVAL_MARKER`, which re-rendering
keeps) with the command that evaluated it, the table `slotvla eval-table --layout main EVAL_DIR` prints
and what the evaluation cost. Refuses an evaluation of other weights: EVAL_DIR's summary.json names the
digest of the checkpoint it served, which must be CKPT's.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from slotvla.checkpoint import CARD_FILE, WEIGHTS_FILE, file_digest
from slotvla.train.card import EVAL_MARKER


def section(eval_dir: Path, command: str, summary: dict) -> str:
    """The card's evaluation section (markdown) for the evaluation in `eval_dir`."""
    table_command = ["slotvla", "eval-table", "--layout", "main", str(eval_dir)]
    table = subprocess.run([sys.executable, "-m", "slotvla.cli", *table_command[1:]], capture_output=True,
                           text=True, check=True).stdout.strip()  # fmt: skip
    table = "\n".join(f"#{line}" if line.startswith("## ") else line for line in table.splitlines())  # under ours
    overall = summary["overall"]
    done = f"{overall['episodes']} of {summary['planned_episodes']} episodes"
    state = "the whole evaluation" if summary.get("complete") else f"part-done: {done}"
    cost = []
    if overall.get("cpu_s") is not None:
        server = eval_dir / "server_cpu.json"  # written by slotvla_eval.main_job
        server_s = json.loads(server.read_text())["cpu_s"] if server.is_file() else None
        served = "" if server_s is None else f" and {server_s / 3600:.2f} for the policy server (`server_cpu.json`)"
        cost = [
            f"What it cost: {overall['cpu_s'] / 3600:.2f} CPU hours for the evaluator and its workers "
            f"(`overall.cpu_s` of summary.json){served}, over {overall['env_steps']:,} env steps.",
            "",
        ]
    return "\n".join([
        "## Evaluation",
        "",
        "Served by `slotvla serve` and evaluated through it by `slotvla eval` (trial i of a task starts from",
        "the suite's fixed initial state i, none of which the training demos start from):",
        "",
        "```bash",
        command,
        " ".join(table_command),
        "```",
        "",
        f"Printed by the last command ({state}):",
        "",
        table,
        "",
        *cost,
    ])  # fmt: skip


def main(argv: list[str]) -> int:
    ckpt, eval_dir, command = Path(argv[0]), Path(argv[1]), argv[2]
    summary = json.loads((eval_dir / "summary.json").read_text())
    served, ours = summary["policy"]["checkpoint_digest"], file_digest(ckpt / WEIGHTS_FILE)
    if served != ours:
        sys.exit(f"{eval_dir} evaluated weights {served}, {ckpt} holds {ours}: evaluate it again")
    card = ckpt / CARD_FILE
    text = card.read_text()
    if EVAL_MARKER not in text:
        sys.exit(f"{card}: no line {EVAL_MARKER!r}; expected a card written by `slotvla train`")
    head = text.split(EVAL_MARKER, 1)[0]
    card.write_text(f"{head}{EVAL_MARKER}\n\n{section(eval_dir, command, summary)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
