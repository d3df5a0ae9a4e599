"""slotvla_bench.action_agreement on a LIBERO+ file whose demo actions are a checkpoint's own answers."""

from __future__ import annotations

import json

import h5py
import numpy as np
import torch

from slotvla.checkpoint import save_checkpoint
from slotvla.data.annotate import write_episode
from slotvla.model.config import DecoderConfig, EncoderConfig, preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.policy import SlotVLAPolicy
from slotvla_bench import action_agreement

SIZE, T = 32, 6


def test_agreement_is_total_on_the_policys_own_actions_and_drops_only_where_they_differ(tmp_path):
    torch.manual_seed(0)
    cfg = preset_config("orc", "tiny", image_size=SIZE, num_slots=4, kept_slots=2, num_relation_queries=2,
                        d_model=32, slot_mlp_hidden=32, encoder=EncoderConfig(grid=4, conv_channels=(8, 16, 32)),
                        decoder=DecoderConfig(d_model=32, n_layers=1, n_heads=2, d_ff=64))  # fmt: skip
    ckpt = tmp_path / "ckpt"
    save_checkpoint(SlotVLA(cfg), ckpt)
    bench = action_agreement
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (T, SIZE, SIZE, 3), dtype=np.uint8)
    proprio = rng.normal(size=(T, 8)).astype(np.float32)
    instruction = "put the bowl on the plate"
    own = bench.replay(SlotVLAPolicy.from_checkpoint(ckpt), rgb, proprio, instruction)  # (T, 7)
    actions = own.copy()
    actions[:, 0] = np.where(own[:, 0] > 0, -0.9, 0.9)  # x always far from the answer, the rest equal
    path = tmp_path / "plus" / "suite" / "task.hdf5"
    path.parent.mkdir(parents=True)
    with h5py.File(path, "w") as f:
        f.attrs.update(suite="suite", task_name="task", instruction=instruction, camera="agentview",
                       image_size=SIZE, objects=json.dumps(["bowl_1", "robot"]), relevant=json.dumps([True, True]))
        g = f.create_group("data/demo_0")
        write_episode(g, {"rgb": rgb, "depth": np.zeros((T, SIZE, SIZE), np.float16),
                          "instance": np.zeros((T, SIZE, SIZE), np.uint8), "boxes": np.zeros((T, 2, 4), np.float32),
                          "box_valid": np.zeros((T, 2), bool), "actions": actions, "proprio": proprio,
                          "states": np.zeros((T, 3)), "frame_index": np.arange(T)})  # fmt: skip
        g.attrs["complete"] = True
    r = bench.agreement(str(ckpt), str(tmp_path / "plus"), None, "all", episodes=5)
    assert (r["episodes"], r["frames"]) == (1, T)
    assert r["bin_accuracy"]["x"] == 0.0 and r["mean_abs_error"]["x"] > 0.5
    for d in bench.DIMS[1:]:
        assert r["bin_accuracy"][d] == 1.0 and r["mean_abs_error"][d] == 0.0, d
