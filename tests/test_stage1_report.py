"""slotvla_bench.stage1_report on a small stage-1 checkpoint and small LIBERO+ files (no simulator):
its kept cover is the card's figure, split per task and object."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from slotvla.checkpoint import save_checkpoint
from slotvla.data.annotate import write_episode
from slotvla.data.dataset import LiberoPlusWindows, collate
from slotvla.model.config import DecoderConfig, EncoderConfig, preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.train.matcher import HungarianMatcher
from slotvla.train.quality import stage1_quality
from slotvla.train.stage1 import Stage1Objective
from slotvla_bench import stage1_report

S = 64  # frame size; the model below is as small as tests/test_train.py's
OBJECTS = ["bowl_1", "plate_1", "cabinet_1", "robot"]
RELEVANT = [True, False, True, True]


def _episode(T: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    instance = np.zeros((T, S, S), np.uint8)
    boxes = np.zeros((T, len(OBJECTS), 4), np.float32)
    for t in range(T):
        for g in range(len(OBJECTS)):
            r, c = 12 * g + 4, (3 * t + 5 * g) % 40
            instance[t, r : r + 8, c : c + 12] = g + 1
            boxes[t, g] = [(c + 6) / S, (r + 4) / S, 12 / S, 8 / S]
    return {"rgb": rng.integers(0, 256, (T, S, S, 3), np.uint8), "depth": np.zeros((T, S, S), np.float16),
            "instance": instance, "boxes": boxes, "box_valid": np.ones((T, len(OBJECTS)), bool),
            "actions": np.zeros((T, 7), np.float32), "proprio": np.zeros((T, 8), np.float32),
            "states": np.zeros((T, 3)), "frame_index": np.arange(T)}  # fmt: skip


@pytest.fixture(scope="module")
def stage1(tmp_path_factory):
    """(checkpoint folder, data folder): a random-weight stage-1 checkpoint and two tasks of 30 demos."""
    root = tmp_path_factory.mktemp("stage1_report")
    data = root / "libero_plus"
    for task in ("open_the_drawer", "put_the_bowl_away"):
        path = data / "libero_goal" / f"{task}.hdf5"
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as f:
            f.attrs.update(suite="libero_goal", task_name=task, instruction=task.replace("_", " "), camera="agentview",
                           image_size=S, objects=json.dumps(OBJECTS), relevant=json.dumps(RELEVANT))  # fmt: skip
            for i in range(30):
                g = f.create_group(f"data/demo_{i}")
                write_episode(g, _episode(6, i))
                g.attrs["complete"] = True
    torch.manual_seed(0)
    model = SlotVLA(preset_config("orc", "tiny", num_slots=6, kept_slots=2, num_relation_queries=4, slot_iters=2,
                                  image_size=S, d_model=64, slot_mlp_hidden=64,
                                  encoder=EncoderConfig(grid=8, conv_channels=(16, 32, 32)),
                                  decoder=DecoderConfig(d_model=64, n_layers=2, n_heads=4, d_ff=128)))  # fmt: skip
    ckpt = save_checkpoint(model, root / "s1")
    run = {"stage": 1, "finished": True, "window": 4, "objective": {"match_objectness": 1.0, "match_relevance": 2.0}}
    (ckpt / "training.json").write_text(json.dumps({"runs": [run]}))
    return ckpt, data, model


def test_the_reports_cover_is_the_cards_split_per_task_and_object(stage1):
    ckpt, data, model = stage1
    torch.set_num_threads(1)
    r = stage1_report.report(ckpt, str(data), "libero_goal", windows=16)

    # the card's figure, as `slotvla train` measures it: the same windows, slot noise and box matching
    val = LiberoPlusWindows(str(data), window=4, suites=["libero_goal"], split="val")
    n = min(len(val), 16)
    idx = [int(i * len(val) / n) for i in range(n)]
    torch.manual_seed(0)
    batches = (collate([val[i] for i in idx[s : s + 8]]) for s in range(0, n, 8))
    card = stage1_quality(model.eval(), Stage1Objective(None, HungarianMatcher()), batches, torch.device("cpu"), 4)
    assert r["windows"] == n and r["frames"] == card["frames_with_relevant"] == 4 * n
    assert r["kept_cover"] == pytest.approx(card["kept_cover_rate"], abs=1e-3)

    assert sum(t["frames"] for t in r["tasks"].values()) == r["frames"]
    covered = sum(round(t["kept_cover"] * t["frames"]) for t in r["tasks"].values())
    assert covered == round(r["kept_cover"] * r["frames"])
    for t in r["tasks"].values():  # only the relevant objects are reported, and each in every frame of its task
        assert set(t["objects"]) == {"bowl_1", "cabinet_1", "robot"}
        assert all(o["frames"] == t["frames"] and 0 <= o["dropped"] <= 1 for o in t["objects"].values())
        assert all(0 <= o["median_rank"] < r["slots"] for o in t["objects"].values())
    dropping = r["frames"] - covered  # each such frame's kept slots are each counted once
    assert sum(r["kept_in_frames_that_drop"].values()) == dropping * r["kept_slots"]
    assert r["trained_matching"] == {"objectness": 1.0, "relevance": 2.0}
    assert 0 <= r["kept_cover_trained_matching"] <= 1


def test_a_checkpoint_without_a_stage_1_run_is_refused(stage1, tmp_path, capsys):
    ckpt, data, _ = stage1
    other = tmp_path / "s2"
    other.mkdir()
    for name in ("config.json", "model.safetensors"):
        (other / name).write_bytes((ckpt / name).read_bytes())
    (other / "training.json").write_text(json.dumps({"runs": [{"stage": 2, "finished": True, "window": 4}]}))
    assert stage1_report.main(["--checkpoint", str(other), "--data", str(data), "--suite", "libero_goal"]) == 2
    assert "holds no finished stage-1 run" in capsys.readouterr().err
