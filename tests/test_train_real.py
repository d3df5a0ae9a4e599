"""A few hundred steps on a small real LIBERO+ dataset reduce every loss, in both stages.

The data are made here as a user would: two scripted-expert demos of one libero_object task, replayed
into LIBERO+ annotations (RGB, instance masks, boxes, relevance) by the project's own pipeline.
"""

from __future__ import annotations

import json

import pytest
import torch

pytestmark = [pytest.mark.slow, pytest.mark.sim]

# a small slot model at the data's 128 px: two windows of two frames per step keep this to ~2 minutes
SMALL = {"num_slots": 10, "kept_slots": 4, "slot_iters": 2, "num_relation_queries": 8}


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread (two spin against each other on a shared 2-core machine); restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _first_and_last(path, key: str, n: int = 25) -> tuple[float, float]:
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    vals = [r[key] for r in rows if key in r]
    return sum(vals[:n]) / n, sum(vals[-n:]) / n


@pytest.fixture(scope="module")
def plus_root(tmp_path_factory):
    from slotvla.data import demo_file
    from slotvla.data.annotate import AnnotateJob
    from slotvla.data.annotate import run_job as annotate
    from slotvla.data.demos import DemoJob
    from slotvla.data.demos import run_job as make_demos
    from slotvla.libero.env import suite_tasks

    root = tmp_path_factory.mktemp("plus")
    task = sorted(suite_tasks("libero_object"), key=lambda t: t.name)[0]
    made = make_demos(DemoJob(str(root / "demos"), "libero_object", task.task_id, per_task=2, max_tries=4))
    assert made["new_demos"] >= 1
    source = demo_file.demo_path(root / "demos", "libero_object", task.name)
    annotate(AnnotateJob(source=str(source), out=str(root / "plus"), per_task=2))
    return root / "plus"


def test_both_stages_reduce_every_loss_on_real_frames(plus_root, tmp_path):
    from slotvla.checkpoint import load_checkpoint
    from slotvla.train.run import TrainRequest, run_training

    common = {
        "data": str(plus_root),
        "split": "all",
        "window": 2,
        "batch_size": 2,
        "warmup_steps": 10,
        "save_every": 1000,
        "device": "cpu",
        "overrides": SMALL,
        "quality_windows": 8,
    }
    s1 = run_training(
        TrainRequest(stage=1, out=str(tmp_path / "s1"), steps=250, lr=1e-3, relevance_rank=1.0, **common)
    )
    assert s1["finished"] and s1["frames_per_s"] > 0
    log1 = tmp_path / "s1" / "loss_stage1.jsonl"
    terms = ("loss_l1", "loss_giou", "loss_objectness", "loss_mask", "loss_relevance", "loss_relevance_rank")
    for key in (*terms, "loss_track", "loss"):
        first, last = _first_and_last(log1, key)
        assert last < first, f"stage 1 {key}: first 25 steps {first:.4f}, last 25 {last:.4f}"
    s2 = run_training(
        TrainRequest(stage=2, init=str(tmp_path / "s1"), out=str(tmp_path / "s2"), steps=120, lr=1e-3, **common)
    )
    assert s2["finished"]
    first, last = _first_and_last(tmp_path / "s2" / "loss_stage2.jsonl", "loss_action")
    assert last < first, f"stage 2 loss_action: first 25 steps {first:.4f}, last 25 {last:.4f}"
    model = load_checkpoint(tmp_path / "s2")
    assert model.cfg.action_q99 != (1.0,) * 7  # the normaliser came from the data
    # so did the proprio statistics: standardised, the training frames' proprio has mean 0 and std 1
    from slotvla.data.dataset import LiberoPlusWindows

    proprio = torch.from_numpy(LiberoPlusWindows(plus_root, window=2, split="all").proprio())
    z = model.normalize_proprio(proprio)
    assert z.mean(0).abs().max() < 1e-3
    moving = proprio.std(0) > 1e-3  # dimensions whose std was not floored
    assert torch.allclose(z.std(0, unbiased=False)[moving], torch.ones(int(moving.sum())), atol=1e-3)
    card = (tmp_path / "s2" / "README.md").read_text()
    assert "## Stage 1" in card and "## Stage 2" in card and "frames/s" in card
    runs = json.loads((tmp_path / "s2" / "training.json").read_text())["runs"]
    assert [r["stage"] for r in runs] == [1, 2]
    assert runs[0]["objective"]["relevance_rank"] == 1.0 and runs[1]["objective"] is None
    # each run's cost: CPU seconds of its process and data-loader workers, shown in hours on the card
    assert all(r["cpu_s"] > 0 for r in runs) and card.count("CPU hours") == 2
    # stage 2 kept the stage-1 weights of its --init (the modules of SlotVLA.stage1_modules)
    STAGE1 = {"encoder", "language", "language_pos", "slot_attention", "slot_heads", "slot_filter"}
    s1_model = load_checkpoint(tmp_path / "s1")
    a, b = s1_model.state_dict(), model.state_dict()
    assert {k.split(".")[0] for k in a} >= STAGE1
    assert all(torch.equal(a[k], b[k]) for k in a if k.split(".")[0] in STAGE1)
