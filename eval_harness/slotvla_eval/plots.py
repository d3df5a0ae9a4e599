"""PNG plots of a run: success per task, and the histogram of per-step policy latency."""

from __future__ import annotations

import os
from pathlib import Path


def write_plots(out: str | os.PathLike, summary: dict, finals: list[dict]) -> list[str]:
    """Write success_per_task.png and latency_hist.png into `out`; returns the file names."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    out = Path(out)
    tasks = list(summary["per_task"].values())
    nums = [t["task_num"] for t in tasks]
    rates = [t["success_rate"] or 0.0 for t in tasks]
    fig, ax = plt.subplots(figsize=(max(4, 0.6 * len(nums) + 2), 3.2))
    ax.bar([str(n) for n in nums], rates, color="#4878a8")
    avg = summary["overall"]["success_rate"]
    if avg is not None:
        ax.axhline(avg, color="#c44e52", linestyle="--", label=f"average {avg:.2f}")
        ax.legend(loc="lower right")
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("task (paper numbering, sorted alphabetically)")
    ax.set_ylabel("success rate")
    ax.set_title(f"{summary['suite']}: {summary['policy'].get('label', '')}")
    fig.tight_layout()
    fig.savefig(out / "success_per_task.png", dpi=100)
    plt.close(fig)

    lat = [x for r in finals for x in r.get("latency_steps_ms", [])]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    if lat:
        ax.hist(lat, bins=50, color="#55a868")
        p = summary["overall"]["policy_latency_ms"]
        for q, style in (("p50", "-"), ("p99", "--")):
            ax.axvline(p[q], color="k", linestyle=style, label=f"{q} {p[q]:.2f} ms")
        ax.legend()
    ax.set_xlabel("policy latency per step (ms, as the worker saw it)")
    ax.set_ylabel("steps")
    fig.tight_layout()
    fig.savefig(out / "latency_hist.png", dpi=100)
    plt.close(fig)
    return ["success_per_task.png", "latency_hist.png"]
