"""In-process step latency (batch 1) and throughput (batch 32) of a SlotVLA policy on this machine.

    python -m slotvla_bench.policy_step [--variant orc] [--checkpoint DIR] [--steps 30] [--json]
                                        [--pauses-ms 0,2,20 [--rounds 2]]

Runs real policy steps (encoder, slot attention with carried slots, filter, relations, greedy decoding
of 7 action tokens) on random upright frames; reports medians over --steps timed steps after warm-up.

`--pauses-ms` also times batch-1 steps that each follow a sleep of P ms, as a server's step follows the
wait for its client's next call: on a VM a step after a pause runs slower than back to back (cold
caches and branch predictors, a vCPU woken from halt), which is part of what a served step costs over
an in-process loop. Each round runs every pause's steps in turn (all of one pause, then the next), and
`--rounds` repeats that, so the machine's drift hits every pause alike.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np
import torch

from slotvla.model.config import preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.policy import SlotVLAPolicy


def time_batch(policy: SlotVLAPolicy, batch: int, steps: int, pause_s: float = 0.0) -> list[float]:
    """Seconds per step for `steps` steps of `batch` episodes that carry their slots, each step after a
    sleep of `pause_s` (untimed)."""
    rng = np.random.default_rng(0)
    size, cams = policy.cfg.image_size, len(policy.cfg.cameras)
    images = rng.integers(0, 256, (batch, cams, size, size, 3), dtype=np.uint8)
    proprio = rng.normal(size=(batch, policy.cfg.proprio_dim)).astype(np.float32)
    states = [policy.new_episode("put the bowl on the plate", seed=i) for i in range(batch)]
    for _ in range(3):  # warm-up: allocator, oneDNN kernels
        states = policy.step(states, images, proprio).states
    times = []
    for _ in range(steps):
        if pause_s:
            time.sleep(pause_s)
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
    p.add_argument("--pauses-ms", default=None, help="comma-separated pauses before each batch-1 step, e.g. 0,2,20")
    p.add_argument("--rounds", type=int, default=2, help="rounds over --pauses-ms (default 2)")
    args = p.parse_args()
    pauses = []
    if args.pauses_ms:
        try:
            pauses = [float(x) for x in args.pauses_ms.split(",")]
        except ValueError:
            p.error(f"--pauses-ms is {args.pauses_ms!r}, expected comma-separated milliseconds such as 0,2,20")
        if any(not (x >= 0 and math.isfinite(x)) for x in pauses):
            p.error(f"--pauses-ms is {args.pauses_ms!r}, expected finite pauses >= 0")
    if args.rounds < 1:
        p.error(f"--rounds is {args.rounds}, expected >= 1")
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
    if pauses:
        per_pause: dict[float, list[float]] = {x: [] for x in pauses}
        for _ in range(args.rounds):
            for x in pauses:
                per_pause[x] += time_batch(policy, 1, args.steps, x / 1e3)
        report["batch1_latency_ms_p50_after_pause_ms"] = {
            f"{x:g}": round(1e3 * statistics.median(t), 2) for x, t in per_pause.items()
        }
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>32}: {v}")


if __name__ == "__main__":
    main()
