"""Checkpoints: round trip gives identical actions; broken files fail with a message naming the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from slotvla.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from slotvla.model.config import preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.policy import SlotVLAPolicy


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(1)
    return save_checkpoint(SlotVLA(preset_config("orc", "tiny")), tmp_path_factory.mktemp("ckpt") / "orc")


def run_episode(policy: SlotVLAPolicy, steps: int = 3) -> np.ndarray:
    rng = np.random.default_rng(0)
    state = policy.new_episode("put the bowl on the plate", seed=5)
    actions = []
    for _ in range(steps):
        images = rng.integers(0, 256, (1, 1, 128, 128, 3), dtype=np.uint8)
        result = policy.step([state], images, rng.normal(size=(1, 8)).astype(np.float32))
        state = result.states[0]
        actions.append(result.actions[0])
    return np.stack(actions)


def test_saved_and_reloaded_checkpoint_acts_identically(ckpt):
    torch.manual_seed(1)
    original = SlotVLAPolicy.from_model(SlotVLA(preset_config("orc", "tiny")))
    reloaded = SlotVLAPolicy.from_checkpoint(ckpt)
    np.testing.assert_array_equal(run_episode(original), run_episode(reloaded))
    assert reloaded.spec.checkpoint_digest.startswith("sha256:")
    assert {p.name for p in ckpt.iterdir()} == {"config.json", "model.safetensors", "README.md"}


def test_truncated_weights_name_the_file(ckpt, tmp_path):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text((ckpt / "config.json").read_text())
    data = (ckpt / "model.safetensors").read_bytes()
    (broken / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"model.safetensors .* truncated or corrupt"):
        load_checkpoint(broken)


def test_config_that_does_not_match_weights_names_the_tensors(ckpt, tmp_path):
    other = tmp_path / "mismatch"
    other.mkdir()
    (other / "model.safetensors").write_bytes((ckpt / "model.safetensors").read_bytes())
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["d_model"] = 64  # every slot-side tensor now has another shape
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"config.json does not match model.safetensors: .*differ in shape"):
        load_checkpoint(other)


def test_variant_mismatch_reports_missing_tensors(ckpt, tmp_path):
    other = tmp_path / "variant"
    other.mkdir()
    (other / "model.safetensors").write_bytes((ckpt / "model.safetensors").read_bytes())
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["variant"] = "oc"  # an oc model has no relation encoder
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"not in the config.s model .*relation_encoder"):
        load_checkpoint(other)


def test_missing_files_and_unknown_keys(ckpt, tmp_path):
    with pytest.raises(CheckpointError, match=r"missing config\.json"):
        load_checkpoint(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"variant": "orc", "slots": 3}))
    with pytest.raises(CheckpointError, match=r"unknown keys \['slots'\]"):
        load_checkpoint(tmp_path)


def test_no_pickle_in_the_weights_file(ckpt):
    head = (ckpt / "model.safetensors").read_bytes()[:8]
    header_len = int.from_bytes(head, "little")
    header = json.loads((ckpt / "model.safetensors").read_bytes()[8 : 8 + header_len])
    assert header["__metadata__"]["format"] == "pt"
