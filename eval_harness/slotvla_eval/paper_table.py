"""The paper's main table (its Table "Benchmark on LIBERO+") and its three L-Goal ablation tables,
with our runs beside its figures.

One table per suite, in the paper's order (Goal, Spatial, Object, Long): our dense, OC and ORC
columns from `summary.json` files, then the paper's OpenVLA, OC and ORC columns, labelled as the
paper's (7B-scale models, 224 px). Rows: Average, No. Token, GMACs per step, Task 1..10.

The paper's "GFLOPs" row counts multiply-accumulates (its 2,112 for OpenVLA matches a MAC count of
a 7B decoder over ~300 tokens), so it stands beside our GMACs per step, not our GFLOPs.

The ablation tables (`ablation_tables_markdown`) are laid out the same way, our OC and ORC columns per
setting then the paper's, each run placed by the model settings its summary records.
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


# --- the paper's L-Goal ablations -------------------------------------------------------------------
#
# Its tables "Ablation study on Task-Aware Slot Filtering" (tab:language_condition, L-Goal columns),
# "... on number of object tokens" (tab:token_scaling) and "... on the effect of temporal consistency"
# (tab:temporal_tracking): OC and ORC on L-Goal, 16 slots and 16 relation queries, 4 kept slots and
# slot carryover unless the table changes one of them, 20 rollouts per task. A run's column is found
# from what its summary records about the served model (ModelInfo's slots, object_tokens,
# slot_filter and slot_carryover), never from its folder name.

ABLATION_SUITE = "libero_goal"
ABLATION_VARIANTS = ("oc", "orc")
_FACTS = ("slots", "object_tokens", "relation_tokens", "slot_filter", "slot_carryover")


@dataclass(frozen=True)
class RunFacts:
    """What one run's summary.json says about its model, as the ablation tables need it."""

    folder: str
    variant: str
    slots: int
    object_tokens: int
    relation_tokens: int
    slot_filter: bool
    slot_carryover: bool
    preset: str | None

    def describe(self) -> str:
        kept = f"filter keeping {self.object_tokens}" if self.slot_filter else "filter off"
        return (f"{VARIANT_TITLES[self.variant]} with {self.slots} slots, {kept}, "
                f"carryover {'on' if self.slot_carryover else 'off'}")


@dataclass(frozen=True)
class PaperCell:
    """The paper's figures for one variant in one ablation column; None where the paper prints none."""

    average: float
    tokens: int  # from the paper's L-Goal configuration: N_S (+ 16 relation queries for ORC)
    gmacs: float | None = None
    tasks: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Setting:
    """One column of an ablation table (per variant): the runs that belong in it and the paper's figures."""

    name: str  # column head, e.g. "without", "8 tokens"
    wants: str  # what a run in this column is, for error messages
    slot_filter: bool | None  # None: either (the 16-token column: kept 16 of 16 passes what no filter does)
    object_tokens: int | None  # None: all slots (the filter is off)
    slot_carryover: bool
    paper: dict[str, PaperCell]

    def matches(self, r: RunFacts) -> bool:
        return ((self.slot_filter is None or r.slot_filter == self.slot_filter)
                and (self.object_tokens is None or r.object_tokens == self.object_tokens)
                and r.slot_carryover == self.slot_carryover)


@dataclass(frozen=True)
class AblationTable:
    """One of the paper's ablation tables: a title, its columns and where its figures come from."""

    key: str  # the --layout name
    title: str
    settings: tuple[Setting, ...]
    source: str


def _main_cell(variant: str) -> PaperCell:
    """The paper's main-table L-Goal column: every ablation's default ("with", "4 tokens") setting."""
    col = next(c for c in PAPER_MAIN[ABLATION_SUITE] if c.name == VARIANT_TITLES[variant])
    return PaperCell(col.average, col.tokens, col.gmacs, col.tasks)


_MAIN = Setting("with", "with the filter on keeping 4 slots and slot carryover on (the main table's L-Goal run)",
                True, 4, True, {v: _main_cell(v) for v in ABLATION_VARIANTS})

ABLATION_TABLES: dict[str, AblationTable] = {t.key: t for t in (
    AblationTable("filter", "Task-aware slot filtering", (
        Setting("without", "with the filter off (every slot passed) and slot carryover on", False, None, True, {
            "oc": PaperCell(0.77, 16, None, (0.75, 1.00, 0.95, 0.60, 1.00, 0.90, 0.35, 0.40, 0.90, 0.80)),
            "orc": PaperCell(0.72, 32, None, (0.60, 0.40, 0.70, 0.75, 1.00, 0.85, 0.15, 0.80, 1.00, 0.80)),
        }),
        _MAIN,
    ), "tab:language_condition, its L-Goal columns"),
    AblationTable("tokens", "Number of object tokens", (
        Setting("4 tokens", _MAIN.wants, True, 4, True, _MAIN.paper),
        Setting("8 tokens", "passing 8 object tokens (the filter keeping 8) with slot carryover on", True, 8, True,
                {"oc": PaperCell(0.65, 8), "orc": PaperCell(0.74, 24)}),
        Setting("16 tokens", "passing 16 object tokens (the filter keeping 16, or off on 16 slots) with slot "
                "carryover on", None, 16, True, {"oc": PaperCell(0.77, 16), "orc": PaperCell(0.72, 32)}),
    ), "tab:token_scaling, averages only"),
    AblationTable("temporal", "Temporal consistency by slot carryover", (
        Setting("without", "with slot carryover off and the filter on keeping 4 slots", True, 4, False,
                {"oc": PaperCell(0.38, 4), "orc": PaperCell(0.40, 20)}),
        _MAIN,
    ), "tab:temporal_tracking, averages only"),
)}
ABLATION_LAYOUTS = (*ABLATION_TABLES, "ablations")  # "ablations": all three tables


def run_facts(folder: str, summary: dict) -> RunFacts:
    """The model facts of one run, refusing runs the ablation tables cannot place."""
    policy = summary.get("policy", {})
    variant = policy.get("variant")
    if variant not in ABLATION_VARIANTS:
        raise ValueError(f"{folder}: policy variant {variant!r}, expected a served checkpoint of variant oc | orc "
                         "(the paper's ablations are of OC and ORC)")
    if summary.get("suite") != ABLATION_SUITE:
        raise ValueError(f"{folder}: suite {summary.get('suite')!r}, expected {ABLATION_SUITE} "
                         "(the paper's ablations are on L-Goal)")
    missing = [k for k in _FACTS if k not in policy]
    if missing:
        raise ValueError(f"{folder}/summary.json: its policy block records no {', '.join(missing)} (written "
                         "before ModelInfo carried them); evaluate its checkpoint again into the same folder "
                         f"(python -m slotvla_eval.main_job --checkpoint CKPT --suite {ABLATION_SUITE} --out "
                         f"{folder}): no finished episode runs again, and the summary is rewritten with them")
    return RunFacts(folder, variant, int(policy["slots"]), int(policy["object_tokens"]),
                    int(policy["relation_tokens"]), bool(policy["slot_filter"]), bool(policy["slot_carryover"]),
                    policy.get("preset"))


def _check_one_change(facts: list[RunFacts]) -> None:
    """Refuse runs that are not their variant's main run with at most one ablated setting changed."""
    every = [s for t in ABLATION_TABLES.values() for s in t.settings]
    for r in facts:
        if not any(s.matches(r) for s in every):
            raise ValueError(f"{r.folder}: {r.describe()} fits no ablation column (each changes one setting of "
                             "the main run: filter off, kept slots 8 or 16, or carryover off)")
    mains: dict[str, RunFacts] = {}
    for variant in ABLATION_VARIANTS:
        found = [r for r in facts if r.variant == variant and _MAIN.matches(r)]
        if not found:
            raise ValueError(f"no {VARIANT_TITLES[variant]} run {_MAIN.wants} among the folders given; every "
                             "ablation table compares against it")
        if len(found) > 1:
            raise ValueError(f"{' and '.join(r.folder for r in found)} are both the {VARIANT_TITLES[variant]} run "
                             f"{_MAIN.wants}: give one")
        mains[variant] = found[0]
    for r in facts:
        m = mains[r.variant]
        for name, mine, theirs in (("slots", r.slots, m.slots), ("preset", r.preset, m.preset),
                                   ("relation tokens", r.relation_tokens, m.relation_tokens)):
            if mine != theirs:
                raise ValueError(f"{r.folder}: {name} {mine}, expected the {theirs} of the main "
                                 f"{VARIANT_TITLES[r.variant]} run {m.folder} (an ablation changes one setting)")


def _ablation_block(table: AblationTable, cells: list[tuple[str, Setting, RunFacts, dict]]) -> str:
    """One Markdown table from (variant, setting, run, summary) cells: our columns, then the paper's."""
    ours = [s for _, _, _, s in cells]
    heads = [f"{VARIANT_TITLES[v]} {st.name} (ours)" + ("" if s["complete"] else ", incomplete")
             for v, st, _, s in cells]
    paper = [st.paper[v] for v, st, _, _ in cells]
    theirs_heads = [f"{VARIANT_TITLES[v]} {st.name} (paper)" for v, st, _, _ in cells]
    tasks = list(ours[0]["per_task"])

    def row(name: str, mine: list[str], theirs: list[str]) -> str:
        return f"| {name} | " + " | ".join(mine + theirs) + " |"

    lines = [f"## {table.title} ({SUITE_TITLES[ABLATION_SUITE]})", "", row("", heads, theirs_heads),
             "|---|" + "---|" * (len(heads) + len(theirs_heads)),
             row("**Average**", [_fmt(s["overall"]["success_rate"]) for s in ours], [_fmt(c.average) for c in paper]),
             row("**No. Token**", [_num(s["overall"].get("visual_tokens_per_step")) for s in ours],
                 [str(c.tokens) for c in paper]),
             row("**GMACs / step**", [_num(s["policy"].get("gmacs_per_step")) for s in ours],
                 ["-" if c.gmacs is None else f"{c.gmacs:,}" for c in paper])]
    for name in tasks:
        num = ours[0]["per_task"][name]["task_num"]
        theirs = [_fmt(c.tasks[num - 1]) if c.tasks and num <= len(c.tasks) else "-" for c in paper]
        lines.append(row(f"Task {num}", [_fmt(s["per_task"][name]["success_rate"]) for s in ours], theirs))
    lines.append("")
    for (_, _, r, s), head in zip(cells, heads, strict=True):
        lines.append(f"- {head}: {r.describe()}; {run_counts(s)}, checkpoint "
                     f"{s['policy'].get('checkpoint_digest', '-')} ({r.folder})")
    lines.append(f"- paper ({table.source}): 7B-scale models (Llama-2 decoder, DINOv2 + SigLIP at 224 px), 20 "
                 "rollouts per task; its No. Token follows from its L-Goal configuration (16 slots, 16 relation "
                 "queries) and its only GMACs are the main table's")
    return "\n".join(lines) + "\n"


def ablation_tables_markdown(runs: list[tuple[str, dict]], layout: str = "ablations") -> str:
    """The paper's L-Goal ablation tables (`layout`: filter | tokens | temporal, or ablations for all three)
    from (folder, summary.json) pairs, our OC and ORC columns beside the paper's."""
    if layout not in ABLATION_LAYOUTS:
        raise ValueError(f"layout {layout!r}, expected one of {' | '.join(ABLATION_LAYOUTS)}")
    if not runs:
        raise ValueError("no summaries: give the results folders of `slotvla eval`")
    seen = [folder for folder, _ in runs]
    twice = sorted({f for f in seen if seen.count(f) > 1})
    if twice:
        raise ValueError(f"{', '.join(twice)} given twice: give each results folder once")
    facts = [run_facts(folder, s) for folder, s in runs]
    _check_one_change(facts)
    summaries = dict(runs)
    tasks = {folder: list(s["per_task"]) for folder, s in runs}
    first = runs[0][0]
    for folder, t in tasks.items():
        if t != tasks[first]:
            raise ValueError(f"{folder} covers other tasks than {first}; evaluate every run on the same --tasks")
    blocks = []
    for table in ([ABLATION_TABLES[layout]] if layout in ABLATION_TABLES else ABLATION_TABLES.values()):
        cells = []
        for variant in ABLATION_VARIANTS:
            for st in table.settings:
                found = [r for r in facts if r.variant == variant and st.matches(r)]
                if not found:
                    raise ValueError(f"table '{table.title}', column {VARIANT_TITLES[variant]} {st.name}: no "
                                     f"{VARIANT_TITLES[variant]} run {st.wants} among the folders given")
                if len(found) > 1:
                    raise ValueError(f"table '{table.title}', column {VARIANT_TITLES[variant]} {st.name}: "
                                     f"{' and '.join(r.folder for r in found)} both fit ({st.wants}); give one")
                cells.append((variant, st, found[0], summaries[found[0].folder]))
        blocks.append(_ablation_block(table, cells))
    return "\n".join(blocks)
