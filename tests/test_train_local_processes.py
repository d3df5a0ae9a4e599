"""`slotvla train` on a CPU splits each step's batch over one process per usable core (DDP over gloo)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from slotvla.data.annotate import write_episode
from slotvla.train.local_processes import SPLIT_BATCH_ENV, processes_for, split_batch
from slotvla.train.trainer import StepBatchSampler
from slotvla.train.window import batch_draw

SIZE = 128  # the tiny preset's image size


@pytest.mark.parametrize(
    ("requested", "batch", "cores", "threads", "expected"),
    [
        ("auto", 8, 2, 1, 2),
        ("auto", 8, 1, 1, 1),
        ("auto", 8, 6, 1, 4),  # the most processes that split the batch evenly
        ("auto", 3, 2, 1, 1),  # an odd batch stays in one process
        ("auto", 8, 64, 1, 8),
        ("auto", 8, 4, 2, 2),  # two threads each: half as many processes
        ("1", 8, 16, 1, 1),
        ("4", 8, 1, 1, 4),  # asked for: even beyond the cores
    ],
)
def test_how_many_processes_share_a_step(requested, batch, cores, threads, expected):
    assert processes_for(requested, batch, cores, threads) == expected


def test_a_count_that_does_not_split_the_batch_is_refused():
    with pytest.raises(ValueError, match="--procs is 3, expected a number >= 1 that divides --batch-size 8"):
        processes_for("3", 8, 4)
    with pytest.raises(ValueError, match="--procs is 'many'"):
        processes_for("many", 8, 4)


def test_ranks_read_the_windows_one_process_would(monkeypatch):
    # one global draw per step, sliced per rank: 2 ranks x 4 read what 1 x 8 reads, in the same order
    one = StepBatchSampler(1000, 8, seed=3, start=0, stop=5)
    ranks = [StepBatchSampler(1000, 4, seed=3, start=0, stop=5, rank=r, world=2) for r in (0, 1)]
    assert [a + b for a, b in zip(*ranks, strict=True)] == list(one)
    monkeypatch.setenv(SPLIT_BATCH_ENV, "1")
    assert split_batch(8, 2) == 4
    with pytest.raises(ValueError, match="does not split evenly over 3"):
        split_batch(8, 3)
    monkeypatch.delenv(SPLIT_BATCH_ENV)
    assert split_batch(8, 2) == 8  # a torchrun the user started: --batch-size is per process


@pytest.mark.parametrize(
    "draw",
    [torch.randn, lambda shape: torch.rand(shape), lambda shape: torch.randint(256, shape)],
    ids=["slot noise", "fed-token mask", "fed-token bins"],
)
def test_ranks_draw_the_noise_one_process_would(draw):
    # every rank's generator starts from the run's seed; each keeps its rows of the whole step's draw
    torch.manual_seed(7)
    one = [batch_draw(draw, (8, 3, 5), share=(0, 1)) for _ in range(2)]  # two steps of one process
    ranks = []
    for rank in (0, 1):
        torch.manual_seed(7)
        ranks.append([batch_draw(draw, (4, 3, 5), share=(rank, 2)) for _ in range(2)])
    for step in range(2):
        assert torch.equal(torch.cat([ranks[0][step], ranks[1][step]]), one[step])
    assert not torch.equal(ranks[0][0], ranks[1][0])  # the two halves of a step draw different noise


def _toy_libero_plus(root: Path) -> None:
    """One task, four short episodes of two drifting boxes, in the annotator's own layout."""
    path = root / "libero_object" / "pick_up_the_box.hdf5"
    path.parent.mkdir(parents=True)
    rng = np.random.default_rng(0)
    T = 6
    with h5py.File(path, "w") as f:
        f.attrs.update(suite="libero_object", task_name=path.stem, instruction="pick up the box",
                       camera="agentview", image_size=SIZE, objects=json.dumps(["box_1", "robot"]),
                       relevant=json.dumps([True, True]))  # fmt: skip
        for i in range(4):
            instance = np.zeros((T, SIZE, SIZE), np.uint8)
            boxes = np.zeros((T, 2, 4), np.float32)
            for t in range(T):
                for g in range(2):
                    r, c = 20 + 40 * g, 10 + 8 * t + i
                    instance[t, r : r + 16, c : c + 24] = g + 1
                    boxes[t, g] = [(c + 12) / SIZE, (r + 8) / SIZE, 24 / SIZE, 16 / SIZE]
            g = f.create_group(f"data/demo_{i}")
            write_episode(g, {
                "rgb": rng.integers(0, 256, (T, SIZE, SIZE, 3), dtype=np.uint8),
                "depth": (instance > 0).astype(np.float16),
                "instance": instance,
                "boxes": boxes,
                "box_valid": np.ones((T, 2), bool),
                "actions": rng.uniform(-1, 1, (T, 7)).astype(np.float32),
                "proprio": rng.normal(size=(T, 8)).astype(np.float32),
                "states": np.zeros((T, 3)),
                "frame_index": np.arange(T),
            })  # fmt: skip
            g.attrs["complete"] = True


@pytest.mark.slow
def test_the_train_command_splits_stage2_over_the_cores_and_stage1_when_asked(tmp_path):
    from slotvla.cores import usable_cores

    _toy_libero_plus(tmp_path / "data")
    launched = ("WORLD_SIZE", "RANK", "LOCAL_RANK", SPLIT_BATCH_ENV)
    env = {k: v for k, v in os.environ.items() if k not in launched}
    common = [sys.executable, "-m", "slotvla.cli", "train", "--data", str(tmp_path / "data"), "--steps", "2",
              "--batch-size", "4", "--window", "3", "--quality-windows", "2", "--json", "-"]  # fmt: skip

    def train(out: str, *extra: str) -> tuple[dict, list[str]]:
        r = subprocess.run([*common, *extra, "--out", str(tmp_path / out)], env=env, capture_output=True,
                           text=True, timeout=600)  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
        assert (tmp_path / out / "model.safetensors").is_file()
        return json.loads((tmp_path / out / "training.json").read_text())["runs"][-1], r.stdout.splitlines()

    s1, _ = train("s1", "--stage", "1", "--slots", "4")
    assert s1["world"] == 1  # stage 1 stays in one process unless asked: its tracking loss spans the batch
    split, printed = train("s1_split", "--stage", "1", "--slots", "4", "--procs", "2")
    assert split["world"] == 2 and split["batch_size"] == 4 and split["finished"]  # the step's batch, as asked
    assert split["batch_per_process"] == 2
    card = (tmp_path / "s1_split" / "README.md").read_text()
    assert "batch 4 a step (2 in each of 2 processes)" in card
    assert split["cpu_s"] > 0 and "--procs 2" in split["command"]
    assert len(printed) == 1 and json.loads(printed[0])["world"] == 2  # one summary: rank 0's
    s2, _ = train("s2", "--stage", "2", "--init", str(tmp_path / "s1"))
    assert s2["world"] == processes_for("auto", 4, usable_cores()) and s2["finished"]


def test_procs_on_a_gpu_is_refused_not_dropped(tmp_path):
    from slotvla.cli import main

    # GPUs train one process each, started by torchrun: --procs there would be silently ignored
    with pytest.raises(SystemExit, match="--procs 2 splits a step over CPU processes; on cuda"):
        main(["train", "--stage", "2", "--data", str(tmp_path), "--device", "cuda", "--procs", "2",
              "--out", str(tmp_path / "out")])  # fmt: skip
