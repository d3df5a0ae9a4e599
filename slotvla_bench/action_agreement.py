"""How closely a checkpoint's served actions follow the demonstrations, replayed frame by frame.

    python -m slotvla_bench.action_agreement --checkpoint DIR --data data/libero_plus \
        [--suites libero_object] [--split train|val|all] [--episodes 20] [--json]

Each LIBERO+ episode is stepped through `SlotVLAPolicy.step` exactly as the server steps it (one
episode, slots carried over the whole episode, greedy decoding) on the demo's own frames and proprio,
and each answer is compared with the demo's action at that frame. This is open loop: the policy never
sees the consequences of its own actions, so it measures what the decoder learned, not task success.

Printed per action dimension (x, y, z, rx, ry, rz, gripper): how often the greedy bin is the demo's
bin, and the mean absolute error in the normalised units the bins cut ([-1, 1] between the
checkpoint's q01 and q99; the gripper is -1 open, +1 closed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from slotvla.data.dataset import LiberoPlusWindows
from slotvla.policy import SlotVLAPolicy

DIMS = ("x", "y", "z", "rx", "ry", "rz", "gripper")


def replay(policy: SlotVLAPolicy, rgb: np.ndarray, proprio: np.ndarray, instruction: str) -> np.ndarray:
    """rgb (T, H, W, 3) uint8 upright, proprio (T, P) -> the policy's actions (T, 7) in env units."""
    state = policy.new_episode(instruction, seed=0)
    out = []
    for t in range(len(rgb)):
        r = policy.step([state], rgb[t][None, None], proprio[t][None].astype(np.float32))
        state = r.states[0]
        out.append(r.actions[0])
    return np.stack(out)


def agreement(checkpoint: str, data: str, suites: list[str] | None, split: str, episodes: int) -> dict:
    policy = SlotVLAPolicy.from_checkpoint(checkpoint)
    windows = LiberoPlusWindows(data, window=1, suites=suites, split=split)
    if not windows.episodes:
        raise SystemExit(f"no {split!r} episodes under {data} (suites {suites or 'all'})")
    # evenly spaced over the split, so every task is represented
    picks = np.linspace(0, len(windows.episodes) - 1, min(episodes, len(windows.episodes))).round().astype(int)
    codec = policy.codec
    hits, errors, frames = np.zeros(7), np.zeros(7), 0
    for i in sorted(set(picks.tolist())):
        ep = windows.episodes[i]
        g = windows._file(ep.path)["data"][ep.key]
        demo = torch.from_numpy(np.asarray(g["actions"], dtype=np.float32))
        served = torch.from_numpy(replay(policy, np.asarray(g["rgb"]), np.asarray(g["proprio"]), ep.instruction))
        hits += (codec.to_bins(served) == codec.to_bins(demo)).float().sum(0).numpy()
        errors += (codec.normalize(served) - codec.normalize(demo)).abs().sum(0).numpy()
        frames += len(demo)
    return {
        "checkpoint": checkpoint,
        "checkpoint_digest": policy.spec.checkpoint_digest,
        "split": split,
        "episodes": len(set(picks.tolist())),
        "frames": frames,
        "bin_accuracy": {d: round(float(h / frames), 3) for d, h in zip(DIMS, hits, strict=True)},
        "mean_abs_error": {d: round(float(e / frames), 4) for d, e in zip(DIMS, errors, strict=True)},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", default="data/libero_plus")
    p.add_argument("--suites", default=None, help="comma-separated (default: all in --data)")
    p.add_argument("--split", default="train", choices=("train", "val", "all"))
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if not Path(args.checkpoint).is_dir():
        raise SystemExit(f"--checkpoint {args.checkpoint}: not a checkpoint directory")
    r = agreement(args.checkpoint, args.data, args.suites.split(",") if args.suites else None, args.split,
                  args.episodes)  # fmt: skip
    if args.json:
        print(json.dumps(r))
        return
    print(f"{r['checkpoint']} ({r['checkpoint_digest'][:19]}...), {r['split']}: {r['episodes']} episodes, "
          f"{r['frames']} frames")  # fmt: skip
    print(f"{'':>16}" + "".join(f"{d:>9}" for d in DIMS))
    print(f"{'bin accuracy':>16}" + "".join(f"{r['bin_accuracy'][d]:>9.3f}" for d in DIMS))
    print(f"{'mean abs error':>16}" + "".join(f"{r['mean_abs_error'][d]:>9.4f}" for d in DIMS))


if __name__ == "__main__":
    main()
