"""The training loop shared by both stages: AdamW, warmup + cosine LR, AMP on GPU, DDP, resume.

A run writes into its output directory:

    train_state_stage{N}/   model + optimizer + step + RNG (see train_state.py), every `save_every`
    loss_stage{N}.jsonl     one record per step: every loss term, lr, frames/s
    loss_stage{N}.png       the plot of that log

Restarting the same command continues from the last saved step with the same optimizer and RNG
states; the batch of step s depends only on (seed, s), so a resumed run draws the same batches as an
uninterrupted one would.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from slotvla.cpu_time import process_cpu_s
from slotvla.train.distributed import Runtime, barrier, mean_across, sum_over_ranks
from slotvla.train.loss_log import LossLog, plot_loss_log
from slotvla.train.train_state import find_train_state, load_train_state, save_train_state

Objective = Callable[[nn.Module, dict, torch.device], tuple[dict[str, Tensor], dict]]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings of one stage (the model's own settings live in ModelConfig)."""

    stage: int
    steps: int = 2000
    batch_size: int = 8  # windows per step and per process
    lr: float = 3e-4
    min_lr_ratio: float = 0.1  # cosine decays to lr * min_lr_ratio
    warmup_steps: int = 50
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    save_every: int = 100
    seed: int = 0
    num_workers: int = 0
    amp: bool = True  # bfloat16 autocast, on CUDA only
    stop_after: int | None = None  # stop this process after this many steps (chunked runs, tests)

    def __post_init__(self) -> None:
        if self.stage not in (1, 2):
            raise ValueError(f"stage is {self.stage}, expected 1 or 2")
        for name in ("steps", "batch_size", "save_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} is {getattr(self, name)}, expected >= 1")
        if self.lr <= 0:
            raise ValueError(f"TrainConfig.lr is {self.lr}, expected > 0")
        if self.stop_after is not None and self.stop_after < 1:
            raise ValueError(f"TrainConfig.stop_after is {self.stop_after}, expected >= 1 or None")


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warmup to cfg.lr, then cosine decay to cfg.lr * min_lr_ratio at cfg.steps."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / span)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


class StepBatchSampler:
    """Batch sampler for steps start..stop-1: step s's indices depend only on (seed, s, rank).

    Windows are drawn with replacement from one global draw of batch_size * world indices per step,
    of which each rank takes its own slice; no sampler state needs saving to resume.
    """

    def __init__(self, n_items: int, batch_size: int, seed: int, start: int, stop: int, rank: int = 0, world: int = 1):
        if n_items < 1:
            raise ValueError("the training dataset is empty; expected at least one window")
        self.n, self.b, self.seed, self.start, self.stop = n_items, batch_size, seed, start, stop
        self.rank, self.world = rank, world

    def indices(self, step: int) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + step)
        draw = torch.randint(self.n, (self.b * self.world,), generator=g)
        return draw[self.rank * self.b : (self.rank + 1) * self.b].tolist()

    def __iter__(self) -> Iterator[list[int]]:
        for step in range(self.start, self.stop):
            yield self.indices(step)

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


class _ObjectiveModule(nn.Module):
    """Calls the objective inside forward(), so that DDP's gradient hooks see the whole step."""

    def __init__(self, model: nn.Module, objective: Objective, device: torch.device):
        super().__init__()
        self.model, self.objective, self.device = model, objective, device
        self.extras: dict = {}

    def forward(self, batch: dict) -> dict[str, Tensor]:
        losses, self.extras = self.objective(self.model, batch, self.device)
        return losses


@dataclass
class TrainResult:
    """What a run did: steps reached, throughput, and the mean of each logged value over its last steps."""

    stage: int
    start_step: int
    end_step: int
    frames_per_s: float
    wall_s: float
    final: dict[str, float] = field(default_factory=dict)
    resumed: bool = False
    # CPU and wall seconds the processes before this one spent up to the state it resumed from (every
    # earlier chunk, killed ones included); None when resumed from a state that did not record it
    earlier_cpu_s: float | None = 0.0
    earlier_wall_s: float | None = 0.0


def fit(
    model: nn.Module,
    objective: Objective,
    trainable: list[nn.Parameter],
    dataset: Dataset,
    collate: Callable[[list[Any]], dict],
    cfg: TrainConfig,
    out_dir: str | Path,
    runtime: Runtime,
    window: int,
    prepare: Callable[[nn.Module], None] | None = None,
    extra_state: dict[str, Any] | None = None,
    metrics: Callable[[dict], dict[str, float]] | None = None,
) -> TrainResult:
    """Train `trainable` (a subset of model's parameters) on `objective` for cfg.steps steps.

    prepare(model) runs after model.train() (stage 2 freezes the stage-1 modules there); extra_state
    is saved with each training state and checked on resume (stage, model config, normaliser).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    device = runtime.device
    model.to(device)
    model.train()
    if prepare is not None:
        prepare(model)
    train_ids = {id(p) for p in trainable}
    for p in model.parameters():
        p.requires_grad_(id(p) in train_ids)
    optimizer = torch.optim.AdamW(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay)
    state_dir = out / f"train_state_stage{cfg.stage}"
    # what sets the LR schedule and the step's draw: a resume under another one would not be a run of
    # either budget (a longer --steps on a finished folder would restart the cosine part-way)
    budget = {"steps": cfg.steps, "batch_size": cfg.batch_size * runtime.world, "lr": cfg.lr,
              "warmup_steps": cfg.warmup_steps, "min_lr_ratio": cfg.min_lr_ratio}
    # through JSON once, so that tuples compare equal to the lists a saved state gives back
    extra = json.loads(json.dumps({"stage": cfg.stage, "budget": budget, **(extra_state or {})}))
    start = 0
    if find_train_state(state_dir) is not None:
        loaded = load_train_state(state_dir, model, optimizer, device)
        for key, value in extra.items():
            if key in ("budget", "init_digest") and key not in loaded.extra:
                continue  # a state saved before states kept their budget, or their --init's digest
            if loaded.extra.get(key) != value:
                raise ValueError(
                    f"{state_dir} was saved with {key}={loaded.extra.get(key)!r}, this run has {value!r}; "
                    "resume with the same command, or choose another --out"
                )
        start = loaded.step
        earlier = loaded.extra.get("spent", {})
    else:
        earlier = {"cpu_s": 0.0, "wall_s": 0.0}
    earlier_cpu_s, earlier_wall_s = earlier.get("cpu_s"), earlier.get("wall_s")
    stop = cfg.steps if cfg.stop_after is None else min(cfg.steps, start + cfg.stop_after)
    step_module: nn.Module = _ObjectiveModule(model, objective, device)
    if runtime.world > 1:
        step_module = torch.nn.parallel.DistributedDataParallel(
            step_module,
            device_ids=[device.index] if device.type == "cuda" else None,
            # The same parameters take part in every step of a run, so DDP learns which once, on the first
            # step, instead of walking the autograd graph for unused ones on every step (torch found none
            # in ORC's stage 2, and an hf decoder trained whole leaves its lm_head out every time).
            static_graph=True,
            broadcast_buffers=False,  # the model's buffers are constants (positions, pixel mean and std)
        )
    log = LossLog(out / f"loss_stage{cfg.stage}.jsonl", resume_step=start) if runtime.is_main else None
    sampler = StepBatchSampler(len(dataset), cfg.batch_size, cfg.seed, start, stop, runtime.rank, runtime.world)
    loader = DataLoader(
        dataset,
        batch_sampler=sampler,
        num_workers=cfg.num_workers,
        collate_fn=collate,
        pin_memory=device.type == "cuda",
        persistent_workers=False,
        # its own generator: creating the iterator must not draw from the global RNG, which the
        # training state restores, or a resumed run would see other slot noise than an unbroken one
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    use_amp = cfg.amp and device.type == "cuda"
    frames_per_step = cfg.batch_size * window * runtime.world
    from tqdm import tqdm

    bar = tqdm(
        total=cfg.steps,
        initial=start,
        file=sys.stderr,
        disable=not runtime.is_main,
        desc=f"stage {cfg.stage}",
        dynamic_ncols=True,
        mininterval=1.0,
    )
    recent: list[dict[str, float]] = []
    timed_frames, timed_s = 0, 0.0
    t_run = time.perf_counter()
    step = start
    t_prev = t_plot = time.perf_counter()
    for step, batch in zip(range(start, stop), loader, strict=False):
        lr = lr_at(step, cfg)
        for g in optimizer.param_groups:
            g["lr"] = lr
        with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=use_amp):
            losses = step_module(batch)
        losses["loss"].backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        inner = (
            step_module.module if isinstance(step_module, torch.nn.parallel.DistributedDataParallel) else step_module
        )
        values = {k: float(v.detach()) for k, v in losses.items()}
        if metrics is not None:
            values.update(metrics(inner.extras))
        values = mean_across(values, runtime)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        now = time.perf_counter()
        dt = now - t_prev
        t_prev = now
        if step > start:  # the first step pays for warm-up (allocator, kernels, workers)
            timed_frames += frames_per_step
            timed_s += dt
        fps = frames_per_step / dt if dt > 0 else 0.0
        record = {**values, "lr": lr, "grad_norm": float(grad_norm), "frames_per_s": fps}
        recent = [*recent[-49:], record]
        if log is not None:
            log.append(step + 1, record)
        bar.update(1)
        bar.set_postfix(loss=f"{values['loss']:.3f}", fps=f"{fps:.1f}", refresh=False)
        done = step + 1
        if done % cfg.save_every == 0 or done == stop:
            # what the run has cost so far, so that a chunk killed after this save is not lost (every
            # rank's CPU since it started, the data-loader workers once reaped; a state saved before
            # states kept it counts from here on)
            cpu_s = sum_over_ranks(process_cpu_s(), runtime)
            if runtime.is_main:
                # and the wall time, throughput and final losses, which a process resuming after the
                # last save (killed during the card's writing) has no steps of its own to measure
                spent = {
                    "cpu_s": (earlier_cpu_s or 0.0) + cpu_s,
                    "wall_s": (earlier_wall_s or 0.0) + time.perf_counter() - t_run,
                    "frames_per_s": timed_frames / timed_s if timed_s > 0 else 0.0,
                    "final": _means(recent),
                }
                save_train_state(state_dir, model, optimizer, done, {**extra, "spent": spent})
                # plotting costs about a second: at the end, and at most once a minute before it
                if done == stop or time.perf_counter() - t_plot > 60:
                    plot_loss_log(out / f"loss_stage{cfg.stage}.jsonl", out / f"loss_stage{cfg.stage}.png")
                    t_plot = time.perf_counter()
            barrier(runtime)
            t_prev = time.perf_counter()  # saving is not training time
    bar.close()
    end = stop if stop > start else start
    if end > start and timed_frames == 0:  # a single-step run: time that one step
        timed_frames, timed_s = frames_per_step, max(1e-9, time.perf_counter() - t_run)
    fps = timed_frames / timed_s if timed_s > 0 else 0.0
    final = _means(recent)
    if end == start and start > 0:  # nothing left to train: what the state saved at the end measured
        fps, final = earlier.get("frames_per_s", 0.0), earlier.get("final", {})
    return TrainResult(
        stage=cfg.stage,
        start_step=start,
        end_step=end,
        frames_per_s=fps,
        wall_s=time.perf_counter() - t_run,
        final=final,
        resumed=start > 0,
        earlier_cpu_s=earlier_cpu_s,
        earlier_wall_s=earlier_wall_s,
    )


def _means(records: list[dict[str, float]]) -> dict[str, float]:
    """The mean of each value over `records` (the last 50 steps' logs), by the keys of the last one."""
    means = {}
    for key in records[-1] if records else {}:
        vals = [r[key] for r in records if key in r]
        means[key] = sum(vals) / len(vals)
    return means
