"""What a pipeline's results cost in CPU hours, from the records its steps committed (run, not imported).

    python3 pipelines/lib/cost.py RUNS SUITE [SUITE ...]

Prints one markdown row per finished or part-done step of each suite and the totals. Every figure is
CPU time, which a shared machine's neighbours do not inflate as they do wall time:

- demos and annotation: `recorded_cpu_s` of the step's `--json` record (its workers, over every run
  that wrote the files);
- training: `cpu_s` of the checkpoint's last run of its own stage in training.json (every rank and
  data-loader worker, summed over resumed chunks);
- evaluation: `overall.cpu_s` of summary.json (the evaluator and its workers) plus the policy server's
  `server_cpu.json` where the main job wrote one.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DATA_RECORDS = [("demos", "demos.json"), ("annotation", "annotate.json"),
                ("noisy demos", "demos_noise.json"), ("noisy annotation", "annotate_noise.json")]  # fmt: skip
CHECKPOINTS = [("stage 1", "s1", 1), ("ORC stage 2", "orc", 2), ("OC stage 2", "oc", 2), ("dense", "dense", 2)]
EVALUATIONS = [("ORC evaluation", "eval-orc"), ("OC evaluation", "eval-oc"), ("dense evaluation", "eval-dense")]


def training_cpu_s(ckpt: Path, stage: int) -> tuple[float, bool] | None:
    """(CPU seconds, finished) of the checkpoint's last run of `stage`, or None without one."""
    path = ckpt / "training.json"
    if not path.is_file():
        return None
    runs = json.loads(path.read_text())
    runs = [r for r in (runs if isinstance(runs, list) else runs.get("runs", [])) if r.get("stage") == stage]
    if not runs or runs[-1].get("cpu_s") is None:
        return None
    return float(runs[-1]["cpu_s"]), bool(runs[-1].get("finished"))


def evaluation_cpu_s(run: Path) -> tuple[float, str] | None:
    """(CPU seconds, what they count) of an evaluation folder, or None without a summary."""
    path = run / "summary.json"
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    cpu_s = summary["overall"].get("cpu_s") or 0.0
    server = run / "server_cpu.json"
    what = f"{summary['overall']['episodes']} of {summary['planned_episodes']} episodes"
    if server.is_file():
        cpu_s += json.loads(server.read_text())["cpu_s"]
        what += ", with its server"
    return cpu_s, what


def rows(runs: Path, suite: str) -> list[tuple[str, float, str]]:
    """(step, CPU seconds, what and where) of each step of `suite` with a record."""
    out = []
    for step, name in DATA_RECORDS:
        path = runs / suite / name
        if path.is_file():
            out.append((step, float(json.loads(path.read_text())["recorded_cpu_s"]), f"`{path}`"))
    for step, folder, stage in CHECKPOINTS:
        found = training_cpu_s(runs / suite / folder, stage)
        if found is not None:
            cpu_s, finished = found
            out.append((step, cpu_s, f"`{runs / suite / folder}`" + ("" if finished else " (part-done)")))
    for step, folder in EVALUATIONS:
        found = evaluation_cpu_s(runs / suite / folder)
        if found is not None:
            out.append((step, found[0], f"`{runs / suite / folder}`, {found[1]}"))
    return out


def main(argv: list[str]) -> int:
    runs, suites = Path(argv[0]), argv[1:]
    print("| suite | step | CPU hours | record |")
    print("|---|---|---|---|")
    total = 0.0
    for suite in suites:
        suite_rows = rows(runs, suite)
        for step, cpu_s, where in suite_rows:
            print(f"| {suite} | {step} | {cpu_s / 3600:.2f} | {where} |")
        subtotal = sum(r[1] for r in suite_rows)
        total += subtotal
        print(f"| {suite} | **all of the above** | **{subtotal / 3600:.2f}** | |")
    print(f"\nTotal: {total / 3600:.2f} CPU hours.")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
