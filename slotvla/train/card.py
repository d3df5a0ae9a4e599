"""The model card (README.md) of a trained checkpoint, rendered from its training history.

`training.json` beside the weights keeps one record per stage run (command, data, settings, time,
throughput, final losses, stage-1 quality); stage 2 copies the stage-1 records of its --init
checkpoint, so the final card tells the whole story. Evaluation tables are added by hand from the
output of `slotvla eval`, under the marker line, and are kept when the card is re-rendered.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from slotvla.cpu_time import cpu_hours
from slotvla.model.config import ModelConfig
from slotvla.run_record import write_whole

HISTORY_FILE = "training.json"
EVAL_MARKER = "<!-- evaluation: kept when the card is re-rendered -->"


def read_history(ckpt_dir: str | Path | None) -> list[dict[str, Any]]:
    """The training records of a checkpoint directory ([] when it has none)."""
    if ckpt_dir is None:
        return []
    path = Path(ckpt_dir) / HISTORY_FILE
    return json.loads(path.read_text())["runs"] if path.is_file() else []


def write_history(ckpt_dir: str | Path, runs: list[dict[str, Any]]) -> None:
    """Write training.json with the given records, whole or not at all: the pipelines read it to judge
    whether a checkpoint is trained."""
    write_whole(Path(ckpt_dir, HISTORY_FILE), json.dumps({"runs": runs}, indent=2) + "\n")


def history_after(base: list[dict[str, Any]], record: dict[str, Any], continued: bool) -> list[dict[str, Any]]:
    """The training history of a checkpoint that `record`'s run just wrote.

    base: the records of --init's checkpoint when `continued` (the run started from those weights, so
    all of them stay, a same-stage run included: training continued from it), else of the output
    folder itself, whose same-stage records are this run's own earlier chunks and are replaced.
    """
    stage = record["stage"]
    kept = [r for r in base if r["stage"] < stage or (continued and r["stage"] == stage)]
    return [*kept, record]


def _batch(run: dict) -> str:
    """A run's batch in words: `batch_size` is the step's, over every process."""
    world = run.get("world", 1)
    if world == 1:
        return f"batch {run['batch_size']}"
    per = run.get("batch_per_process", run["batch_size"] // world)
    return f"batch {run['batch_size']} a step ({per} in each of {world} processes)"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cpu_hours(run: dict) -> str:
    """", 1.23 CPU hours" for a run that recorded its CPU time (records written before `cpu_s` have none)."""
    return f", {cpu_hours(run['cpu_s'])}" if run.get("cpu_s") is not None else ""


def base_lines(bases: dict[str, dict[str, str]] | None) -> list[str]:
    """Card lines naming the pretrained folders a checkpoint needs and does not contain."""
    return [
        f"- pretrained base `{role}` (not in model.safetensors): `{e['path']}`, content digest `{e['digest']}`"
        for role, e in sorted((bases or {}).items())
    ]


def _model_line(cfg: dict[str, Any]) -> str:
    """What the decoder reads. Dense has no slots: its config still holds the slot settings of the
    preset it was made from, which its network never uses, so the card does not name them."""
    tokens = ModelConfig.from_dict(cfg).visual_tokens_per_step
    if cfg["variant"] == "dense":
        return f"- variant `dense`: the decoder reads the encoder's {tokens} dense visual tokens a step (no slots)"
    relations = f", {cfg['num_relation_queries']} relation queries" if cfg["variant"] == "orc" else ""
    return (
        f"- variant `{cfg['variant']}`, {cfg['num_slots']} slots, {cfg['slot_iters']} slot iterations, "
        f"filter {'on' if cfg['use_filter'] else 'off'} (kept slots {cfg['kept_slots']}), "
        f"carryover {'on' if cfg['carryover'] else 'off'}{relations}: {tokens} visual tokens a step"
    )


def render_card(cfg: dict[str, Any], runs: list[dict[str, Any]], previous_card: str | None = None) -> str:
    """Markdown model card: model, each stage's data/command/settings/figures, kept evaluation text."""
    q01 = [round(x, 4) for x in cfg["action_q01"]]
    q99 = [round(x, 4) for x in cfg["action_q99"]]
    lines = [
        f"# SlotVLA {cfg['variant']} ({cfg['preset']} preset), trained by `slotvla train`",
        "",
        "## Model",
        "",
        _model_line(cfg),
        f"- cameras {', '.join(cfg['cameras'])} at {cfg['image_size']}x{cfg['image_size']} RGB; "
        f"action q01 {q01}, q99 {q99}",
        *base_lines(cfg.get("bases")),
        "",
    ]
    stages_seen: set[int] = set()
    for run in runs:
        resumed = f" (this process resumed at step {run['start_step']})" if run.get("resumed") else ""
        losses = ", ".join(f"{k} {_fmt(v)}" for k, v in sorted(run["final"].items()) if k.startswith("loss"))
        title = f"## Stage {run['stage']} ({run['end_step']} steps)"
        if run["stage"] in stages_seen:
            title = f"## Stage {run['stage']}, continued from `{run.get('init')}` ({run['end_step']} more steps)"
        stages_seen.add(run["stage"])
        lines += [
            title,
            "",
            f"- data: `{run['data']}` split `{run['split']}`: {run['windows']} windows of "
            f"{run['window']} frames from {run['episodes']} episodes",
            f"- command: `{run['command']}`",
            f"- settings: {_batch(run)}, lr {run['lr']}, device {run['device']}, seed {run['seed']}",
            f"- wall time {run['wall_s']:.0f} s{resumed}{_cpu_hours(run)}; "
            f"throughput {run['frames_per_s']:.1f} frames/s",
            f"- final losses (mean of the last 50 steps): {losses}",
        ]
        if run.get("quality"):
            q = run["quality"]
            lines += [
                f"- stage-1 quality on `{run.get('quality_split', 'val')}` "
                f"({q['relevant_boxes']} relevant boxes, {q['frames_with_relevant']} frames, "
                f"{q['transitions']} transitions):",
                f"  - mean IoU of matched boxes of task-relevant objects: {_fmt(q['relevant_box_iou'])}",
                f"  - frames whose kept slots cover every task-relevant object: {_fmt(q['kept_cover_rate'])}",
                f"  - object transitions t -> t+1 kept on the same slot: {_fmt(q['slot_persistence'])}",
            ]
        lines.append("")
    lines += [EVAL_MARKER, ""]
    if previous_card and EVAL_MARKER in previous_card:
        kept = previous_card.split(EVAL_MARKER, 1)[1].strip()
        if kept:
            lines += [kept, ""]
    else:
        lines += ["## Evaluation", "", "Not evaluated yet.", ""]
    return "\n".join(lines)
