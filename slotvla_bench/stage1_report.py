"""Where a stage 1's kept slots miss the task-relevant objects: per task, on its held-out windows.

    python -m slotvla_bench.stage1_report --checkpoint DIR --data DIR[,DIR] --suite SUITE [--windows 256] [--json FILE]

The card's kept cover (`slotvla.train.quality`) counts a frame as covered when the slot matched to each
task-relevant object, by box costs alone, is among the N_S kept ones. This report splits that figure:
per task, how often each relevant object's slot is dropped and its median rank by relevance (the
filter keeps ranks 0 to N_S - 1); what the kept slots of a frame that drops one were matched to (another
relevant object, an object the task does not name, or no object); and the same cover under the matching
the run trained with (its `--match-objectness` and `--match-relevance` costs), which picks the slot the
model itself scores as the object. The windows are those the card's figures come from: evenly spaced
over the `val` split, with the same slot noise.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import sys
from pathlib import Path

import h5py
import torch

from slotvla.checkpoint import load_checkpoint
from slotvla.data.dataset import LiberoPlusWindows, collate
from slotvla.train.card import read_history
from slotvla.train.matcher import HungarianMatcher, MatcherConfig, Matching
from slotvla.train.stage1 import Stage1Objective


class _Recording(HungarianMatcher):
    """The box-cost matcher, keeping the arguments of its last call for a second matching."""

    def __call__(self, *args):
        self.last = args
        return super().__call__(*args)


def _stage1_run(checkpoint: Path) -> dict:
    done = [r for r in read_history(checkpoint) if r.get("stage") == 1 and r.get("finished")]
    if not done:
        raise ValueError(f"{checkpoint / 'training.json'} holds no finished stage-1 run; expected a stage-1 checkpoint")
    return done[-1]


def _relevant_slots(matching: Matching, gt_relevant: torch.Tensor) -> torch.Tensor:
    """(F, K) bool: the slots matched to a task-relevant object."""
    frame, slot, gt = matching.pairs()
    rel = gt_relevant[frame, gt]
    out = torch.zeros(matching.slot_to_gt.shape, dtype=torch.bool)
    out[frame[rel], slot[rel]] = True
    return out


def report(checkpoint: str | Path, data: str, suite: str, windows: int = 256, seed: int = 0) -> dict:
    """-> {"frames", "kept_cover" (box matching, as the card), "kept_cover_trained_matching",
    "kept_in_frames_that_drop": {kind: slots}, "tasks": {task: {"frames", "kept_cover", "objects":
    {name: {"frames", "dropped", "median_rank"}}}}}."""
    checkpoint = Path(checkpoint)
    run = _stage1_run(checkpoint)
    objective = run.get("objective") or {}
    trained = HungarianMatcher(
        MatcherConfig(
            cost_objectness=float(objective.get("match_objectness", 0.0)),
            cost_relevance=float(objective.get("match_relevance", 0.0)),
        )
    )
    model = load_checkpoint(checkpoint).eval()
    val = LiberoPlusWindows(data, window=int(run["window"]), suites=[suite], split="val")
    if len(val) == 0:
        raise ValueError(f"no val windows of suite {suite!r} under {data}")
    n = min(len(val), windows)
    idx = [int(i * len(val) / n) for i in range(n)]
    names = {}  # each task file's object names, in the order of its boxes
    for path in {ep.path for ep in val.episodes}:
        with h5py.File(path, "r", locking=False) as f:
            names[path] = json.loads(f.attrs["objects"])
    recording = _Recording()
    measure = Stage1Objective(None, recording)
    per_task: dict = collections.defaultdict(lambda: {"frames": 0, "covered": 0, "objects": {}})
    kinds: collections.Counter = collections.Counter()
    covered_trained = frames = 0
    torch.manual_seed(seed)  # the slot noise of the card's evaluation
    with torch.no_grad():
        for start in range(0, n, 8):
            chosen = idx[start : start + 8]
            _, ex = measure(model, collate([val[i] for i in chosen]), torch.device("cpu"))
            box, rel, kept = ex["matching"], ex["relevance_logits"], ex["kept"]  # rel (F, K), kept (F, N_S)
            gt_relevant = ex["gt_relevant"].bool()  # (F, G)
            rank = rel.argsort(1, descending=True).argsort(1)  # (F, K): 0 = the filter's first choice
            kept_mask = torch.zeros_like(rel, dtype=torch.bool).scatter_(1, kept, True)
            by_training = _relevant_slots(trained(*recording.last), gt_relevant)
            for f in range(rel.shape[0]):
                ep = val.episodes[val.index[chosen[f // val.window]][0]]
                objects = names[ep.path]
                relevant = [g for g in range(len(objects)) if gt_relevant[f, g] and box.gt_to_slot[f, g] >= 0]
                if not relevant:
                    continue
                frames += 1
                covered_trained += int(not (by_training[f] & ~kept_mask[f]).any())
                task = per_task[ep.path.rsplit("/", 1)[-1].removesuffix(".hdf5")]
                task["frames"] += 1
                dropped = False
                for g in relevant:
                    slot = int(box.gt_to_slot[f, g])
                    o = task["objects"].setdefault(objects[g], {"frames": 0, "dropped": 0, "ranks": []})
                    o["frames"] += 1
                    o["ranks"].append(int(rank[f, slot]))
                    if not kept_mask[f, slot]:
                        o["dropped"] += 1
                        dropped = True
                task["covered"] += int(not dropped)
                if dropped:
                    for slot in kept[f].tolist():
                        g = int(box.slot_to_gt[f, slot])
                        kinds["no object" if g < 0 else "relevant" if gt_relevant[f, g] else "not relevant"] += 1
    if not frames:
        raise ValueError(f"no val frame of suite {suite!r} under {data} shows a task-relevant object")
    tasks = {}
    for name, t in sorted(per_task.items()):
        objects = {
            o: {"frames": v["frames"], "dropped": round(v["dropped"] / v["frames"], 3),
                "median_rank": statistics.median(v["ranks"])}
            for o, v in sorted(t["objects"].items())
        }  # fmt: skip
        tasks[name] = {"frames": t["frames"], "kept_cover": round(t["covered"] / t["frames"], 3), "objects": objects}
    return {
        "checkpoint": str(checkpoint),
        "suite": suite,
        "windows": n,
        "frames": frames,
        "kept_slots": int(kept.shape[1]),
        "slots": int(rel.shape[1]),
        "kept_cover": round(sum(t["covered"] for t in per_task.values()) / frames, 3),
        "kept_cover_trained_matching": round(covered_trained / frames, 3),
        "trained_matching": {"objectness": trained.config.cost_objectness, "relevance": trained.config.cost_relevance},
        "kept_in_frames_that_drop": dict(kinds),
        "tasks": tasks,
    }


def _print(r: dict) -> None:
    print(f"{r['checkpoint']} on {r['suite']}: {r['frames']} held-out frames ({r['windows']} windows)")
    print(f"kept cover {r['kept_cover']:.3f} (box matching, as the card); {r['kept_cover_trained_matching']:.3f} "
          f"under the matching it trained with {r['trained_matching']}")  # fmt: skip
    print(f"kept slots of the frames that drop a relevant object: {r['kept_in_frames_that_drop']}")
    for task, t in r["tasks"].items():
        print(f"{task}: kept cover {t['kept_cover']:.2f} over {t['frames']} frames")
        for name, o in t["objects"].items():
            print(f"    {name:28s} dropped {o['dropped']:.2f}, median rank {o['median_rank']:g} of {r['slots']} "
                  f"(ranks 0-{r['kept_slots'] - 1} are kept)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m slotvla_bench.stage1_report", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a stage-1 checkpoint folder (its training.json is read)")
    p.add_argument("--data", required=True, help="the LIBERO+ folder(s) it trained on, comma-separated")
    p.add_argument("--suite", required=True)
    p.add_argument("--windows", type=int, default=256, help="held-out windows, evenly spaced (the card's 256)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the JSON object here ('-': stdout)")
    args = p.parse_args(argv)
    if args.windows < 1:
        p.error(f"--windows is {args.windows}, expected >= 1")
    try:
        r = report(args.checkpoint, args.data, args.suite, args.windows)
    except (ValueError, FileNotFoundError) as e:
        print(f"stage1_report: {e}", file=sys.stderr)
        return 2
    if args.json == "-":
        print(json.dumps(r, indent=2))
        return 0
    _print(r)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
