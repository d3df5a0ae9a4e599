"""Per-step loss log (JSONL, one object per optimiser step) and its PNG plot."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


class LossLog:
    """Appends one JSON line per step; on resume, drops lines past the step the run restarts from.

    A killed run may have logged steps after its last saved state; those steps are trained again
    after the restart, so their old lines are removed to keep exactly one line per step.
    """

    def __init__(self, path: str | Path, resume_step: int = 0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept = [r for r in read_loss_log(self.path) if r["step"] <= resume_step] if resume_step else []
        with self.path.open("w") as f:
            for r in kept:
                f.write(json.dumps(r) + "\n")

    def append(self, step: int, values: dict[str, Any]) -> None:
        """Write one step's record (floats, ints, strings) and flush it to disk."""
        with self.path.open("a") as f:
            f.write(json.dumps({"step": int(step), **values}) + "\n")


def read_loss_log(path: str | Path) -> list[dict[str, Any]]:
    """All complete records of a JSONL loss log (a torn last line from a kill is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def plot_loss_log(log_path: str | Path, png_path: str | Path, keys: list[str] | None = None) -> Path:
    """Plot every loss (keys starting with `loss`) against step, one panel each, with a running mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read_loss_log(log_path)
    if keys is None:
        keys = sorted({k for r in records for k in r if k.startswith("loss")})
    n = max(1, len(keys))
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    for ax, key in zip(axes.flat, keys, strict=False):
        pts = [(r["step"], r[key]) for r in records if isinstance(r.get(key), int | float)]
        if pts:
            steps, vals = zip(*pts, strict=True)
            ax.plot(steps, vals, lw=0.6, alpha=0.5)
            w = max(1, len(vals) // 20)
            smooth = [
                sum(vals[max(0, i - w + 1) : i + 1]) / len(vals[max(0, i - w + 1) : i + 1]) for i in range(len(vals))
            ]
            ax.plot(steps, smooth, lw=1.5)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(keys) :]:
        ax.axis("off")
    fig.tight_layout()
    png_path = Path(png_path)
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return png_path
