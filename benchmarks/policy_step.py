"""In-process step latency (batch 1) and throughput (batch 32) of a SlotVLA policy on this machine.

    python benchmarks/policy_step.py [--variant orc] [--checkpoint DIR] [--steps 30] [--json]

Runs real policy steps (encoder, slot attention with carried slots, filter, relations, greedy decoding
of 7 action tokens) on random upright frames; reports medians over --steps timed steps after warm-up.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from slotvla.model.config import preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.policy import SlotVLAPolicy


def time_batch(policy: SlotVLAPolicy, batch: int, steps: int) -> list[float]:
    """Seconds per step for `steps` steps of `batch` episodes that carry their slots."""
    rng = np.random.default_rng(0)
    size, cams = policy.cfg.image_size, len(policy.cfg.cameras)
    images = rng.integers(0, 256, (batch, cams, size, size, 3), dtype=np.uint8)
    proprio = rng.normal(size=(batch, policy.cfg.proprio_dim)).astype(np.float32)
    states = [policy.new_episode("put the bowl on the plate", seed=i) for i in range(batch)]
    for _ in range(3):  # warm-up: allocator, oneDNN kernels
        states = policy.step(states, images, proprio).states
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        states = policy.step(states, images, proprio).states
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variant", default="orc", choices=("orc", "oc", "dense"))
    p.add_argument("--checkpoint", help="benchmark this checkpoint instead of a fresh tiny model")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    torch.manual_seed(0)
    if args.checkpoint:
        policy = SlotVLAPolicy.from_checkpoint(args.checkpoint)
    else:
        policy = SlotVLAPolicy.from_model(SlotVLA(preset_config(args.variant, "tiny")))
    b1 = time_batch(policy, 1, args.steps)
    b32 = time_batch(policy, 32, max(5, args.steps // 3))
    report = {
        "variant": policy.cfg.variant,
        "torch_threads": torch.get_num_threads(),
        "batch1_latency_ms_p50": round(1e3 * statistics.median(b1), 2),
        "batch1_latency_ms_p90": round(1e3 * float(np.quantile(b1, 0.9)), 2),
        "batch32_step_ms_p50": round(1e3 * statistics.median(b32), 2),
        "batch32_throughput_steps_per_s": round(32 / statistics.median(b32), 1),
        "batch1_throughput_steps_per_s": round(1 / statistics.median(b1), 1),
    }
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>32}: {v}")


if __name__ == "__main__":
    main()
