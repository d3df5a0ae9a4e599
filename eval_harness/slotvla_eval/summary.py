"""`summary.json` and `summary.md` (the paper's table layout) from the episode log."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from slotvla.cpu_time import cpu_hours

SUITE_TITLES = {"libero_goal": "LIBERO-Goal", "libero_spatial": "LIBERO-Spatial",
                "libero_object": "LIBERO-Object", "libero_10": "LIBERO-Long", "libero_90": "LIBERO-90"}


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def _group(records: list[dict]) -> dict:
    """Counts and rates over some episodes; success rate is over those that did not end in error."""
    clean = [r for r in records if r.get("error") is None]
    lat = [x for r in records for x in r.get("latency_steps_ms", [])]
    tok = [(r["visual_tokens_per_step"], r["steps"]) for r in clean
           if r.get("visual_tokens_per_step") is not None]
    batches = [(r["mean_batch_size"], r["steps"]) for r in clean if r.get("mean_batch_size") is not None]
    successes = sum(bool(r["success"]) for r in clean)
    return {
        "success_rate": round(successes / len(clean), 4) if clean else None,
        "episodes": len(records),
        "successes": successes,
        "errors": len(records) - len(clean),
        "restarted": sum(int(r.get("restarted", 0)) for r in records),
        "mean_steps": round(float(np.mean([r["steps"] for r in clean])), 2) if clean else None,
        "mean_wall_s": round(float(np.mean([r["wall_s"] for r in clean])), 3) if clean else None,
        "policy_latency_ms": {"p50": _pct(lat, 50), "p99": _pct(lat, 99)},
        # step-weighted mean over episodes
        "visual_tokens_per_step": (round(sum(t * s for t, s in tok) / max(1, sum(s for _, s in tok)), 3)
                                   if tok else None),
        "mean_batch_size": (round(sum(b * s for b, s in batches) / max(1, sum(s for _, s in batches)), 3)
                            if batches else None),
    }


def build_summary(suite: str, tasks: list[dict], finals: list[dict], runs: list[dict], policy: dict,
                  planned: int) -> dict:
    """The summary object: `suite`, `policy`, `overall`, `per_task` (in table order) and run totals.

    `tasks` is the run's task list in table order, each {"task_num", "task", "instruction"}; `finals`
    the record that counts for each episode; `runs` one entry per invocation (`eval_s`, `env_steps`).
    """
    overall = _group(finals)
    eval_s = sum(r["eval_s"] for r in runs)
    env_steps = sum(r["env_steps"] for r in runs)
    overall["eval_s"] = round(eval_s, 2)
    # known only when every invocation recorded it (local workers; not Ray, not runs written before it)
    cpu = [r.get("cpu_s") for r in runs]
    overall["cpu_s"] = round(sum(cpu), 1) if cpu and None not in cpu else None
    overall["env_steps"] = env_steps
    overall["env_steps_per_s"] = round(env_steps / eval_s, 2) if eval_s > 0 else None
    if overall["visual_tokens_per_step"] is None and policy.get("visual_tokens_per_step") is not None:
        overall["visual_tokens_per_step"] = policy["visual_tokens_per_step"]
    per_task = {}
    for t in tasks:
        mine = [r for r in finals if r["task"] == t["task"]]
        per_task[t["task"]] = {"task_num": t["task_num"], "instruction": t["instruction"], **_group(mine)}
    return {"suite": suite, "policy": policy, "planned_episodes": planned,
            "complete": overall["episodes"] >= planned, "runs": len(runs),
            "overall": overall, "per_task": per_task}


def _fmt(x, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _cpu_hours(overall: dict) -> str:
    cpu_s = overall.get("cpu_s")
    return "" if cpu_s is None else f" ({cpu_hours(cpu_s)}: the evaluator and its workers)"


def summary_markdown(summary: dict) -> str:
    """The paper's table layout: Average and No. Token first, then Task 1-10 sorted alphabetically."""
    o = summary["overall"]
    label = summary["policy"].get("label") or "policy"
    tokens = o.get("visual_tokens_per_step")
    title = SUITE_TITLES.get(summary["suite"], summary["suite"])
    lines = [
        f"# {title}: {label}",
        "",
        f"| | {label} |",
        "|---|---|",
        f"| **Average** | {_fmt(o['success_rate'])} |",
        f"| **No. Token** | {'-' if tokens is None else f'{tokens:g}'} |",
    ]
    for name, t in summary["per_task"].items():
        del name
        lines.append(f"| Task {t['task_num']} | {_fmt(t['success_rate'])} |")
    lines += [
        "",
        f"Episodes {o['episodes']} of {summary['planned_episodes']} planned, {o['successes']} successes, "
        f"{o['errors']} errors, {o['restarted']} restarts after a lost server session. "
        f"Evaluation {_fmt(o['eval_s'], 1)} s over {summary['runs']} invocation(s){_cpu_hours(o)}, "
        f"{_fmt(o['env_steps_per_s'], 1)} env steps/s; policy latency p50 "
        f"{_fmt(o['policy_latency_ms']['p50'])} ms, p99 {_fmt(o['policy_latency_ms']['p99'])} ms.",
        "",
        "Tasks, numbered as in the paper (sorted alphabetically by name):",
        "",
        "| # | task | episodes | success | errors | mean steps |",
        "|---|---|---|---|---|---|",
    ]
    for name, t in summary["per_task"].items():
        lines.append(f"| {t['task_num']} | {name} | {t['episodes']} | {_fmt(t['success_rate'])} | "
                     f"{t['errors']} | {_fmt(t['mean_steps'], 1)} |")
    return "\n".join(lines) + "\n"


def comparison_markdown(summaries: list[dict], labels: list[str] | None = None) -> str:
    """The paper's table with one column per run (e.g. ORC | OC): Average, No. Token, Task 1-N.

    Runs must be of one suite and cover the same tasks; a run with fewer episodes than planned is
    marked, and the footer gives each column's episodes and trials so unequal budgets show.
    """
    if not summaries:
        raise ValueError("no summaries to compare: give at least one results folder")
    suites = {s["suite"] for s in summaries}
    if len(suites) != 1:
        raise ValueError(f"runs are of different suites {sorted(suites)}, expected one suite")
    tasks = [list(s["per_task"]) for s in summaries]
    if any(t != tasks[0] for t in tasks):
        raise ValueError("runs cover different tasks; compare runs of the same --tasks")
    labels = labels or [s["policy"].get("label") or f"run {i + 1}" for i, s in enumerate(summaries)]
    if len(labels) != len(summaries):
        raise ValueError(f"{len(labels)} labels for {len(summaries)} runs, expected one label per run")
    heads = [f"{label}{'' if s['complete'] else ' (incomplete)'}" for label, s in zip(labels, summaries, strict=True)]
    title = SUITE_TITLES.get(summaries[0]["suite"], summaries[0]["suite"])

    def row(name: str, cells: list[str]) -> str:
        return f"| {name} | " + " | ".join(cells) + " |"

    def tokens(s: dict) -> str:
        t = s["overall"].get("visual_tokens_per_step")
        return "-" if t is None else f"{t:g}"

    lines = [f"# {title}", "", row("", heads), "|---|" + "---|" * len(summaries),
             row("**Average**", [_fmt(s["overall"]["success_rate"]) for s in summaries]),
             row("**No. Token**", [tokens(s) for s in summaries])]
    for name in tasks[0]:
        num = summaries[0]["per_task"][name]["task_num"]
        lines.append(row(f"Task {num}", [_fmt(s["per_task"][name]["success_rate"]) for s in summaries]))
    lines.append("")
    for label, s in zip(labels, summaries, strict=True):
        lines.append(f"- {label}: {run_counts(s)}, mean steps {_fmt(s['overall']['mean_steps'], 1)}")
    return "\n".join(lines) + "\n"


def run_counts(summary: dict) -> str:
    """'S successes in E episodes (T per task), X errors': a table footer's account of one run."""
    o = summary["overall"]
    per = sorted({t["episodes"] for t in summary["per_task"].values()})
    trials = str(per[0]) if len(per) == 1 else f"{per[0]}-{per[-1]}"
    return f"{o['successes']} successes in {o['episodes']} episodes ({trials} per task), {o['errors']} errors"


def write_summary(out: str | os.PathLike, summary: dict) -> None:
    """Write summary.json and summary.md, each atomically."""
    out = Path(out)
    for name, text in (("summary.json", json.dumps(summary, indent=2) + "\n"),
                       ("summary.md", summary_markdown(summary))):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        os.replace(tmp, out / name)
