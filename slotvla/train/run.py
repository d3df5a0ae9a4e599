"""One `slotvla train` run as library code: build the model and data, fit one stage, write the result.

The command module only parses flags into a `TrainRequest`; tests and scripts call `run_training`.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from slotvla.cpu_time import process_cpu_s
from slotvla.model.slotvla import SlotVLA


@dataclass(frozen=True)
class TrainRequest:
    """Everything one stage's run needs; mirrors the flags of `slotvla train`."""

    stage: int
    data: str
    out: str
    init: str | None = None
    variant: str = "orc"
    preset: str = "tiny"
    overrides: dict[str, Any] = field(default_factory=dict)  # ModelConfig fields (ablation flags)
    # pretrained local folders by role ("vision" or "dino" + "siglip", "llm"), used when there is no --init
    bases: dict[str, str] = field(default_factory=dict)
    suites: tuple[str, ...] | None = None
    split: str = "train"  # episodes trained on ("all" for tiny datasets whose hash split is lopsided)
    window: int = 4
    steps: int = 2000
    batch_size: int = 8
    lr: float = 3e-4
    warmup_steps: int = 50
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    save_every: int = 100
    stop_after: int | None = None
    workers: int = 0
    device: str = "auto"
    amp: bool = True
    threads: int | None = None  # torch CPU threads; None: 1 on CPU (see run_training)
    seed: int = 0
    track_temperature: float = 0.1
    track_gap: int = 1
    relevance_rank: float = 0.0  # stage 1: weight of the filter's ranking loss
    match_objectness: float = 0.0  # stage 1: objectness term of the matching cost
    match_relevance: float = 0.0  # stage 1: relevance term of the matching cost (relevant objects)
    normalize_proprio: bool = True  # stage 2: the decoder reads o_t standardised with the data's statistics
    fed_token_noise: float = 0.0  # stage 2: chance a teacher-forced action token is a random bin
    quality_windows: int = 256
    command: str | None = None  # recorded in the model card; defaults to this process's argv


def build_model(req: TrainRequest, base_dtype: torch.dtype | None = None) -> SlotVLA:
    """The model to train: --init's checkpoint (with ablation overrides applied) or a fresh preset,
    on the pretrained folders of req.bases; the bases' weights are loaded in `base_dtype`."""
    from slotvla.checkpoint import load_checkpoint
    from slotvla.model.config import preset_config, with_bases

    torch.manual_seed(req.seed)
    if req.init is None:
        if req.stage == 2 and req.variant != "dense":
            raise ValueError(
                "stage 2 freezes the stage-1 encoder, so it needs --init CKPT written by `slotvla train --stage 1`"
            )
        cfg = with_bases(preset_config(req.variant, req.preset, **req.overrides), **req.bases)
        return SlotVLA(cfg, base_dtype)
    if req.bases:
        raise ValueError("--init's checkpoint names its own base folders; drop --vision/--dino/--siglip/--llm")
    model = load_checkpoint(req.init, base_dtype=base_dtype)
    if not req.overrides:
        return model
    cfg = model.cfg.replace(**req.overrides)
    if cfg == model.cfg:
        return model
    # e.g. stage 2 with --kept-slots 8 on a stage-1 checkpoint trained with 4: the stage-1 weights do
    # not depend on such settings, so every tensor whose name and shape still fit is carried over.
    fresh = SlotVLA(cfg, base_dtype)
    old = model.state_dict()
    state = fresh.state_dict()
    for k, v in state.items():
        if k in old and old[k].shape == v.shape:
            state[k] = old[k]
    fresh.load_state_dict(state)
    if req.stage == 2:
        from slotvla.train.stage2 import frozen_modules

        prefixes = {n for n, m in fresh.named_modules() if any(m is f for f in frozen_modules(fresh))}
        lost = [k for k in state if any(k.startswith(p + ".") for p in prefixes) and k not in old]
        lost += [
            k
            for k in state
            if k in old and old[k].shape != state[k].shape and any(k.startswith(p + ".") for p in prefixes)
        ]
        if lost:
            raise ValueError(f"--init {req.init} lacks stage-1 weights for the overridden config: {lost[:3]}")
    return fresh


def _dataset(req: TrainRequest, split: str):
    from slotvla.data.dataset import LiberoPlusWindows

    return LiberoPlusWindows(req.data, window=req.window, suites=list(req.suites) if req.suites else None, split=split)


def _collate():
    from slotvla.data.dataset import collate

    return collate


def dataset_frames(dataset, key: str) -> torch.Tensor:
    """(N, D) float32: `key` ("actions" or "proprio") of every kept frame, for the normalisers."""
    if hasattr(dataset, key):  # LiberoPlusWindows reads them without touching the images
        return torch.as_tensor(np.asarray(getattr(dataset, key)()), dtype=torch.float32)
    # any other dataset of windows: each frame counts once per window it appears in
    return torch.cat([torch.as_tensor(dataset[i][key]) for i in range(len(dataset))]).float()


def dataset_actions(dataset) -> torch.Tensor:
    """(N, 7) every kept action of the dataset's episodes, for the q01/q99 normaliser."""
    return dataset_frames(dataset, "actions")


def proprio_statistics(dataset, floor: float = 1e-3) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-dimension mean and std of the dataset's proprio vectors; std is floored at `floor` so a
    dimension that never moves in the data (a locked joint) does not blow up at serving time."""
    values = dataset_frames(dataset, "proprio").double().numpy()
    if len(values) == 0:
        raise ValueError("the training data has no proprio vectors to normalise with")
    mean, std = values.mean(0), np.maximum(values.std(0), floor)
    return tuple(float(x) for x in mean), tuple(float(x) for x in std)


def _episode_count(dataset) -> int | str:
    for name in ("num_episodes", "episodes"):
        v = getattr(dataset, name, None)
        if v is not None:
            return v() if callable(v) else (v if isinstance(v, int) else len(v))
    return "?"


def _matched_iou(extras: dict) -> dict[str, float]:
    from slotvla.train.box_ops import cxcywh_to_xyxy, paired_box_iou

    frame, slot, gt = extras["matching"].pairs()
    if frame.numel() == 0:
        return {}
    iou = paired_box_iou(
        cxcywh_to_xyxy(extras["boxes"][frame, slot]), cxcywh_to_xyxy(extras["gt_boxes"][frame, gt].float())
    )
    return {"matched_iou": float(iou.mean())}


def _earlier(result, earlier: list[dict], key: str) -> float:
    """CPU or wall seconds (`key`: "cpu_s", "wall_s") of the chunks before this process: from the
    training state it resumed from, which counts killed chunks too; for a state saved before it
    recorded them, the last finished chunk's record (`--stop-after`), else 0."""
    if not result.resumed:
        return 0.0
    spent = result.earlier_cpu_s if key == "cpu_s" else result.earlier_wall_s
    if spent is not None:
        return spent
    return earlier[-1].get(key, 0.0) if earlier else 0.0


def run_training(req: TrainRequest) -> dict[str, Any]:
    """Train one stage as requested; write the checkpoint, log, plot and card; return the summary."""
    from slotvla.actions import ActionCodec, percentiles
    from slotvla.checkpoint import CARD_FILE, WEIGHTS_FILE, file_digest, save_checkpoint
    from slotvla.train.card import history_after, read_history, render_card, write_history
    from slotvla.train.distributed import barrier, setup_runtime, sum_over_ranks, teardown
    from slotvla.train.local_processes import split_batch
    from slotvla.train.losses import Stage1Weights
    from slotvla.train.trainer import TrainConfig, fit

    cpu_at_start = process_cpu_s()
    runtime = setup_runtime(req.device)
    if runtime.device.type == "cpu":
        # One thread unless asked: on this project's shared 2-core machine two intra-op threads made a
        # stage-1 step 40x slower than one (spin-waiting against the other processes), see README.
        torch.set_num_threads(req.threads or 1)
    elif req.threads:
        torch.set_num_threads(req.threads)
    out = Path(req.out)
    # frozen pretrained towers and LM in bf16 on a GPU (they run under bf16 autocast there anyway)
    base_dtype = torch.bfloat16 if runtime.device.type == "cuda" and req.amp else None
    model = build_model(req, base_dtype)
    train_set = _dataset(req, req.split)
    collate = _collate()
    cfg = TrainConfig(
        stage=req.stage,
        steps=req.steps,
        batch_size=split_batch(req.batch_size, runtime.world),  # this process's share of the step
        lr=req.lr,
        warmup_steps=req.warmup_steps,
        weight_decay=req.weight_decay,
        grad_clip=req.grad_clip,
        save_every=req.save_every,
        seed=req.seed,
        num_workers=req.workers,
        amp=req.amp,
        stop_after=req.stop_after,
    )
    if req.stage == 1:
        from slotvla.train.matcher import HungarianMatcher, MatcherConfig
        from slotvla.train.stage1 import Stage1Objective, stage1_parameters

        weights = Stage1Weights(
            relevance_rank=req.relevance_rank,
            track_temperature=req.track_temperature,
            track_max_frame_gap=req.track_gap,
        )
        matching = MatcherConfig(cost_objectness=req.match_objectness, cost_relevance=req.match_relevance)
        objective = Stage1Objective(weights, HungarianMatcher(matching))
        trainable, prepare, metrics = stage1_parameters(model), None, _matched_iou
    else:
        from slotvla.train.stage2 import Stage2Objective, freeze_stage1, stage2_parameters

        q01, q99 = percentiles(dataset_actions(train_set).numpy())
        changes = {"action_q01": q01, "action_q99": q99}
        if req.normalize_proprio:
            changes["proprio_mean"], changes["proprio_std"] = proprio_statistics(train_set)
        model.cfg = model.cfg.replace(**changes)
        objective = Stage2Objective(ActionCodec(q01, q99, model.cfg.action_bins), req.fed_token_noise)
        trainable, prepare = stage2_parameters(model), freeze_stage1
        metrics = lambda ex: {"bin_accuracy": float(ex["bin_accuracy"])}  # noqa: E731
    extra = {"model_config": model.cfg.to_dict(), "window": req.window, "data": str(req.data)}
    if req.init:
        # which weights --init held when this run began: a resume from --init trained again since is
        # refused, and a pipeline must not take this run for one on the new --init
        extra["init_digest"] = file_digest(Path(req.init) / WEIGHTS_FILE)
    result = fit(
        model,
        objective,
        trainable,
        train_set,
        collate,
        cfg,
        out,
        runtime,
        req.window,
        prepare=prepare,
        extra_state=extra,
        metrics=metrics,
    )
    cpu_s = sum_over_ranks(process_cpu_s() - cpu_at_start, runtime)  # every rank's share
    quality = None
    if req.stage == 1 and result.end_step == req.steps and runtime.is_main:
        quality = _quality(model, objective, req, runtime.device, collate)
    summary: dict[str, Any] = {
        "stage": req.stage,
        "out": str(out),
        "variant": model.cfg.variant,
        "start_step": result.start_step,
        "end_step": result.end_step,
        "steps": req.steps,
        "finished": result.end_step == req.steps,
        "frames_per_s": result.frames_per_s,
        "wall_s": result.wall_s,
        "cpu_s": cpu_s,
        "device": str(runtime.device),
        "world": runtime.world,
        "final": result.final,
        "quality": quality,
    }
    if runtime.is_main:
        base = read_history(req.init) if req.init else read_history(out)
        earlier = [r for r in read_history(out) if r["stage"] == req.stage]
        record = {
            **summary,
            "data": str(req.data),
            "split": req.split,
            "windows": len(train_set),
            "window": req.window,
            "episodes": _episode_count(train_set),
            "command": req.command or "slotvla " + shlex.join(sys.argv[1:]),
            "init": req.init,
            "init_digest": extra.get("init_digest"),
            "batch_size": cfg.batch_size * runtime.world,  # the step's windows, over every process
            "batch_per_process": cfg.batch_size,
            "lr": req.lr,
            "seed": req.seed,
            # what a later stage 1 must repeat to be trained the same way (pipelines/ablations.sh)
            "objective": {
                "relevance_rank": req.relevance_rank,
                "match_objectness": req.match_objectness,
                "match_relevance": req.match_relevance,
                "track_temperature": req.track_temperature,
                "track_gap": req.track_gap,
            }
            if req.stage == 1
            else None,
            "resumed": result.resumed,
            # a chunked run (--stop-after, or a kill) sums the wall time of its processes
            "wall_s": result.wall_s + _earlier(result, earlier, "wall_s"),
            "cpu_s": cpu_s + _earlier(result, earlier, "cpu_s"),
            "quality_split": "val" if req.split == "train" else "val (also trained on: --split all)",
        }
        runs = history_after(base, record, continued=req.init is not None)
        previous = (out / CARD_FILE).read_text() if (out / CARD_FILE).is_file() else None
        save_checkpoint(model, out, render_card(model.cfg.to_dict(), runs, previous))
        write_history(out, runs)
        print(
            f"stage {req.stage}: steps {result.start_step}->{result.end_step} of {req.steps}, "
            f"{result.frames_per_s:.1f} frames/s on {runtime.device} x{runtime.world} "
            f"(batch {req.batch_size} x window {req.window}), wall {result.wall_s:.0f} s",
            file=sys.stderr,
        )
    barrier(runtime)
    teardown(runtime)
    return summary


def _quality(model, objective, req: TrainRequest, device: torch.device, collate) -> dict[str, Any] | None:
    """Stage-1 quality on up to req.quality_windows evenly spaced windows of the val split."""
    from slotvla.train.quality import stage1_quality

    try:
        val = _dataset(req, "val")
    except (ValueError, FileNotFoundError):
        return None
    if len(val) == 0:
        return None
    n = min(len(val), req.quality_windows)
    idx = [int(i * len(val) / n) for i in range(n)]
    batches = (collate([val[i] for i in idx[s : s + req.batch_size]]) for s in range(0, n, req.batch_size))
    torch.manual_seed(req.seed)  # the slot noise of the evaluation
    # Always matched on box costs alone, whatever the run trained with (--match-*), so that
    # the figures of every stage 1 are measured the same way and can be compared.
    from slotvla.train.matcher import HungarianMatcher
    from slotvla.train.stage1 import Stage1Objective

    measure = Stage1Objective(objective.weights, HungarianMatcher())
    return stage1_quality(model, measure, batches, device, req.window)
