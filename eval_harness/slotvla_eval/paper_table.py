"""The paper's main table (its Table "Benchmark on LIBERO+") with our runs beside its figures.

One table per suite, in the paper's order (Goal, Spatial, Object, Long): our dense, OC and ORC
columns from `summary.json` files, then the paper's OpenVLA, OC and ORC columns, labelled as the
paper's (7B-scale models, 224 px). Rows: Average, No. Token, GMACs per step, Task 1..10.

The paper's "GFLOPs" row counts multiply-accumulates (its 2,112 for OpenVLA matches a MAC count of
a 7B decoder over ~300 tokens), so it stands beside our GMACs per step, not our GFLOPs.
"""

from __future__ import annotations

from dataclasses import dataclass

from slotvla_eval.summary import SUITE_TITLES, run_counts

SUITE_ORDER = ("libero_goal", "libero_spatial", "libero_object", "libero_10")
VARIANT_ORDER = ("dense", "oc", "orc")
VARIANT_TITLES = {"dense": "Dense", "oc": "OC", "orc": "ORC"}


@dataclass(frozen=True)
class PaperColumn:
    """One column of the paper's main table: success per task 1..10 (alphabetical), tokens, MACs."""

    name: str
    average: float
    tokens: int
    gmacs: float  # the paper's "GFLOPs" row, a multiply-accumulate count
    tasks: tuple[float, ...]


def _columns(*rows: tuple) -> tuple[PaperColumn, ...]:
    return tuple(PaperColumn(*row) for row in rows)


# Transcribed from the paper's Table "Benchmark on LIBERO+" (tab:main_results), 20 rollouts per task.
PAPER_MAIN: dict[str, tuple[PaperColumn, ...]] = {
    "libero_goal": _columns(
        ("OpenVLA", 0.77, 256, 2112, (0.60, 0.95, 0.70, 0.50, 0.95, 0.90, 0.75, 0.90, 0.90, 0.52)),
        ("OC", 0.77, 4, 561, (0.90, 0.50, 0.90, 0.75, 1.00, 0.95, 0.35, 1.00, 0.60, 0.85)),
        ("ORC", 0.86, 20, 697, (0.70, 0.75, 1.00, 1.00, 0.95, 1.00, 0.85, 0.50, 0.90, 1.00)),
    ),
    "libero_spatial": _columns(
        ("OpenVLA", 0.72, 256, 2112, (0.82, 0.95, 0.82, 0.92, 0.70, 0.85, 0.88, 0.73, 0.82, 0.62)),
        ("OC", 0.48, 4, 568, (0.70, 0.90, 0.00, 0.75, 0.80, 0.70, 0.70, 0.15, 0.00, 0.00)),
        ("ORC", 0.60, 28, 723, (0.65, 0.20, 0.40, 0.85, 0.90, 0.75, 0.65, 0.45, 0.80, 0.35)),
    ),
    "libero_object": _columns(
        ("OpenVLA", 0.70, 256, 2112, (0.75, 0.70, 0.85, 0.45, 0.95, 0.60, 0.45, 0.80, 0.50, 0.70)),
        ("OC", 0.90, 4, 568, (0.85, 0.80, 1.00, 1.00, 1.00, 0.95, 0.90, 0.95, 0.85, 0.70)),
        ("ORC", 0.91, 28, 723, (0.95, 0.80, 1.00, 1.00, 0.70, 0.95, 1.00, 0.85, 0.95, 0.90)),
    ),
    "libero_10": _columns(
        ("OpenVLA", 0.56, 256, 2112, (0.75, 0.90, 0.55, 0.55, 0.40, 0.75, 0.40, 0.60, 0.35, 0.40)),
        ("OC", 0.12, 4, 568, (0.50, 0.00, 0.10, 0.10, 0.15, 0.05, 0.10, 0.05, 0.00, 0.15)),
        ("ORC", 0.31, 28, 723, (0.20, 0.00, 0.40, 0.15, 0.40, 0.65, 0.55, 0.20, 0.10, 0.40)),
    ),
}


def _fmt(x, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _num(x) -> str:
    return "-" if x is None else f"{float(x):,.3g}" if float(x) < 10 else f"{float(x):,.0f}"


def _by_suite_and_variant(summaries: list[dict]) -> dict[str, dict[str, dict]]:
    """{suite: {variant: summary}}; refuses runs that are not served checkpoints or that repeat a column."""
    table: dict[str, dict[str, dict]] = {}
    for s in summaries:
        variant = s["policy"].get("variant")
        if variant not in VARIANT_ORDER:
            label = s["policy"].get("label") or "a run"
            raise ValueError(f"{label} of {s['suite']} has policy variant {variant!r}, expected a served "
                             f"checkpoint of variant {' | '.join(VARIANT_ORDER)}")
        if variant in table.setdefault(s["suite"], {}):
            raise ValueError(f"two runs of {s['suite']} are variant {variant!r}: give one run per suite and variant")
        table[s["suite"]][variant] = s
    return table


def main_table_markdown(summaries: list[dict]) -> str:
    """One Markdown table per suite: our variants' columns, then the paper's, and a footer per run."""
    if not summaries:
        raise ValueError("no summaries: give the results folders of `slotvla eval`")
    grouped = _by_suite_and_variant(summaries)
    order = [s for s in SUITE_ORDER if s in grouped] + sorted(set(grouped) - set(SUITE_ORDER))
    blocks = []
    for suite in order:
        ours = [grouped[suite][v] for v in VARIANT_ORDER if v in grouped[suite]]
        paper = PAPER_MAIN.get(suite, ())
        heads = [f"{VARIANT_TITLES[s['policy']['variant']]} (ours)" + ("" if s["complete"] else ", incomplete")
                 for s in ours] + [f"{c.name} (paper)" for c in paper]
        tasks = list(ours[0]["per_task"])
        if any(list(s["per_task"]) != tasks for s in ours):
            raise ValueError(f"runs of {suite} cover different tasks; evaluate every variant on the same --tasks")

        def row(name: str, mine: list[str], theirs: list[str]) -> str:
            return f"| {name} | " + " | ".join(mine + theirs) + " |"

        lines = [f"## {SUITE_TITLES.get(suite, suite)}", "", row("", heads, []),
                 "|---|" + "---|" * len(heads),
                 row("**Average**", [_fmt(s["overall"]["success_rate"]) for s in ours],
                     [_fmt(c.average) for c in paper]),
                 row("**No. Token**", [_num(s["overall"].get("visual_tokens_per_step")) for s in ours],
                     [str(c.tokens) for c in paper]),
                 row("**GMACs / step**", [_num(s["policy"].get("gmacs_per_step")) for s in ours],
                     [f"{c.gmacs:,}" for c in paper])]
        for name in tasks:
            num = ours[0]["per_task"][name]["task_num"]
            theirs = [_fmt(c.tasks[num - 1]) if num <= len(c.tasks) else "-" for c in paper]
            lines.append(row(f"Task {num}", [_fmt(s["per_task"][name]["success_rate"]) for s in ours], theirs))
        lines.append("")
        for head, s in zip(heads, ours, strict=False):
            lines.append(f"- {head}: {run_counts(s)}, checkpoint {s['policy'].get('checkpoint_digest', '-')}")
        if paper:
            lines.append("- paper: 7B-scale models (Llama-2 decoder, DINOv2 + SigLIP at 224 px), 20 rollouts per task")
        blocks.append("\n".join(lines) + "\n")
    return "\n".join(blocks)
