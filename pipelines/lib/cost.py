"""What a pipeline's results cost in CPU hours, from the records its steps committed (run, not imported).

    python3 pipelines/lib/cost.py ROOT FOLDER [FOLDER ...]

Prints one markdown row per step with a record in each ROOT/FOLDER (a suite of the main table, or the
ablations' folder): its data records, then each checkpoint folder in it with a training.json and each
evaluation folder with a summary.json, and the totals. Every figure is CPU time, which a shared
machine's neighbours do not inflate as they do wall time:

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


def training_cpu_s(ckpt: Path) -> tuple[int, float, bool] | None:
    """(stage, CPU seconds, finished) of the checkpoint's own last run, or None without one. A stage-2
    checkpoint's record starts with the stage-1 runs it was built on: its own stage is its last run's."""
    path = ckpt / "training.json"
    if not path.is_file():
        return None
    runs = json.loads(path.read_text())
    runs = runs if isinstance(runs, list) else runs.get("runs", [])
    if not runs or runs[-1].get("cpu_s") is None:
        return None
    return int(runs[-1]["stage"]), float(runs[-1]["cpu_s"]), bool(runs[-1].get("finished"))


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


def rows(folder: Path) -> list[tuple[str, float, str]]:
    """(step, CPU seconds, what and where) of each step in `folder` with a record."""
    out = []
    for step, name in DATA_RECORDS:
        path = folder / name
        if path.is_file():
            out.append((step, float(json.loads(path.read_text())["recorded_cpu_s"]), f"`{path}`"))
    subfolders = sorted(p for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []
    for ckpt in subfolders:
        found = training_cpu_s(ckpt)
        if found is not None:
            stage, cpu_s, finished = found
            out.append((f"train {ckpt.name} (stage {stage})", cpu_s, f"`{ckpt}`" + ("" if finished else ", part-done")))
    for run in subfolders:
        found = evaluation_cpu_s(run)
        if found is not None:
            out.append((f"evaluate ({run.name})", found[0], f"`{run}`, {found[1]}"))
    return out


def main(argv: list[str]) -> int:
    root, folders = Path(argv[0]), argv[1:]
    print("| folder | step | CPU hours | record |")
    print("|---|---|---|---|")
    total = 0.0
    for name in folders:
        folder_rows = rows(root / name)
        for step, cpu_s, where in folder_rows:
            print(f"| {name} | {step} | {cpu_s / 3600:.2f} | {where} |")
        subtotal = sum(r[1] for r in folder_rows)
        total += subtotal
        print(f"| {name} | **all of the above** | **{subtotal / 3600:.2f}** | |")
    print(f"\nTotal: {total / 3600:.2f} CPU hours.")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
