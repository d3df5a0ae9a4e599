"""The policy API: slot carryover, independence without it, Top-k, and batching across steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from slotvla.model.config import preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.policy import SlotVLAPolicy


def make_policy(variant: str = "orc", **overrides) -> SlotVLAPolicy:
    torch.manual_seed(0)
    return SlotVLAPolicy.from_model(SlotVLA(preset_config(variant, "tiny", **overrides)))


@pytest.fixture(scope="module")
def orc() -> SlotVLAPolicy:
    return make_policy("orc")


def frames(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, size=(n, 1, 128, 128, 3), dtype=np.uint8)
    proprio = rng.normal(size=(n, 8)).astype(np.float32)
    return images, proprio


def test_carryover_makes_step_depend_on_history(orc):
    images, proprio = frames(2)
    episode = orc.new_episode("put the bowl on the plate", seed=3)
    after_first = orc.step([episode], images[:1], proprio[:1]).states
    carried = orc.step(after_first, images[1:2], proprio[1:2])
    fresh = orc.step([episode], images[1:2], proprio[1:2])
    assert carried.states[0].step == 2 and fresh.states[0].step == 1
    assert not torch.allclose(carried.states[0].slots, fresh.states[0].slots, atol=1e-4)


def test_without_carryover_steps_are_independent():
    policy = make_policy("orc", carryover=False)
    images, proprio = frames(2)
    episode = policy.new_episode("put the bowl on the plate", seed=3)
    after_first = policy.step([episode], images[:1], proprio[:1]).states
    later = policy.step(after_first, images[1:2], proprio[1:2])
    fresh = policy.step([episode], images[1:2], proprio[1:2])
    torch.testing.assert_close(later.states[0].slots, fresh.states[0].slots)
    np.testing.assert_array_equal(later.actions, fresh.actions)


def test_topk_keeps_exactly_k_slots_of_highest_relevance(orc):
    images, proprio = frames(3)
    episodes = [orc.new_episode("open the top drawer of the cabinet", seed=s) for s in range(3)]
    result = orc.step(episodes, images, proprio, explain=True)
    for exp in result.explanations:
        assert exp.kept.shape == (orc.cfg.kept_slots,)
        assert len(set(exp.kept.tolist())) == orc.cfg.kept_slots
        dropped = np.setdiff1d(np.arange(orc.cfg.num_slots), exp.kept)
        assert exp.relevance[exp.kept].min() >= exp.relevance[dropped].max()
        assert np.all(np.diff(exp.kept) > 0), "kept slots keep their slot order"


def test_filter_off_passes_every_slot():
    policy = make_policy("oc", use_filter=False)
    assert policy.spec.visual_tokens_per_step == policy.cfg.num_slots
    images, proprio = frames(1)
    exp = policy.step([policy.new_episode("put the bowl on the plate", 0)], images, proprio, explain=True)
    np.testing.assert_array_equal(exp.explanations[0].kept, np.arange(policy.cfg.num_slots))



def test_a_filter_keeping_every_slot_acts_as_the_filter_off():
    """Why pipelines/ablations.sh trains one model for "filter off" and "16 of 16 tokens" on L-Goal."""
    kept_all = make_policy("orc", num_slots=16, num_relation_queries=16, kept_slots=16)
    off = SlotVLAPolicy.from_model(SlotVLA(kept_all.cfg.replace(use_filter=False)))
    off.model.load_state_dict(kept_all.model.state_dict())
    images, proprio = frames(2)
    pair = (kept_all, off)
    states = [[p.new_episode("put the bowl on the stove", seed=1)] for p in pair]
    for t in range(2):  # the second step starts from carried slots
        obs = (images[t : t + 1], proprio[t : t + 1])
        a, b = (p.step(s, *obs, explain=True) for p, s in zip(pair, states, strict=True))
        np.testing.assert_array_equal(a.explanations[0].kept, np.arange(16))
        np.testing.assert_array_equal(a.explanations[0].kept, b.explanations[0].kept)
        np.testing.assert_array_equal(a.actions, b.actions)
        states = [a.states, b.states]

@pytest.mark.parametrize("variant", ["orc", "oc", "dense"])
def test_batch_at_different_steps_matches_each_alone(variant):
    policy = make_policy(variant)
    images, proprio = frames(4, seed=1)
    a = policy.new_episode("pick up the alphabet soup and place it in the basket", seed=1)
    b = policy.new_episode("put the bowl on the plate", seed=2)  # a shorter instruction: padding in the batch
    a1 = policy.step([a], images[:1], proprio[:1]).states[0]
    alone_a = policy.step([a1], images[1:2], proprio[1:2])
    alone_b = policy.step([b], images[2:3], proprio[2:3])
    together = policy.step([a1, b], images[1:3], proprio[1:3])
    np.testing.assert_allclose(together.actions[0], alone_a.actions[0], atol=1e-5)
    np.testing.assert_allclose(together.actions[1], alone_b.actions[0], atol=1e-5)
    if variant != "dense":
        torch.testing.assert_close(together.states[0].slots, alone_a.states[0].slots, atol=1e-5, rtol=0)
        torch.testing.assert_close(together.states[1].slots, alone_b.states[0].slots, atol=1e-5, rtol=0)


def test_step_leaves_input_states_untouched(orc):
    images, proprio = frames(1)
    episode = orc.new_episode("put the bowl on the plate", seed=0)
    first = orc.step([episode], images, proprio)
    again = orc.step([episode], images, proprio)
    assert episode.step == 0 and episode.slots is None
    np.testing.assert_array_equal(first.actions, again.actions)


def test_actions_are_seven_dims_inside_the_normalised_range(orc):
    images, proprio = frames(2)
    result = orc.step([orc.new_episode("put the bowl on the plate", s) for s in range(2)], images, proprio)
    assert result.actions.shape == (2, 7) and result.actions.dtype == np.float32
    assert np.all(np.abs(result.actions) <= 1.0)


@pytest.mark.parametrize(
    ("images", "proprio", "message"),
    [
        (np.zeros((1, 1, 64, 64, 3), np.uint8), np.zeros((1, 8), np.float32), "expected (1, 1, 128, 128, 3)"),
        (np.zeros((1, 1, 128, 128, 4), np.uint8), np.zeros((1, 8), np.float32), "128x128 RGB"),
        (np.zeros((1, 1, 128, 128, 3), np.float32), np.zeros((1, 8), np.float32), "uint8"),
        (np.zeros((1, 1, 128, 128, 3), np.uint8), np.zeros((1, 7), np.float32), "proprio has shape (1, 7)"),
        (np.zeros((1, 1, 128, 128, 3), np.uint8), np.full((1, 8), np.nan, np.float32), "NaN"),
    ],
)
def test_bad_inputs_are_named(orc, images, proprio, message):
    episode = orc.new_episode("put the bowl on the plate", 0)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        orc.step([episode], images, proprio)


def test_empty_instruction_is_rejected(orc):
    with pytest.raises(ValueError, match="instruction is empty"):
        orc.new_episode("   ", 0)


def test_episode_memory_is_small(orc):
    images, proprio = frames(1)
    state = orc.step([orc.new_episode("put the bowl on the plate", 0)], images, proprio).states[0]
    # language (M, d) + noise (K, d) + slots (K, d), float32
    expected = (len(orc.tokenizer.encode("put the bowl on the plate")) + 2 * orc.cfg.num_slots) * orc.cfg.d_model * 4
    assert state.nbytes() == expected


def test_flushing_denormals_leaves_the_default_checkpoints_actions_unchanged():
    from pathlib import Path

    ckpt = Path(__file__).resolve().parents[1] / "checkpoints" / "slotvla-orc-tiny"
    flushed = SlotVLAPolicy.from_checkpoint(ckpt)
    exact = SlotVLAPolicy.from_checkpoint(ckpt, flush_denormal=False)
    rng = np.random.default_rng(0)
    size = flushed.spec.image_size
    states = [p.new_episode("pick up the butter and place it in the basket", 0) for p in (flushed, exact)]
    try:
        for _ in range(20):  # slots carried, so differences would compound
            images = rng.integers(0, 256, (1, 1, size, size, 3), dtype=np.uint8)
            proprio = rng.normal(0, 0.1, (1, 8)).astype(np.float32)
            a, b = (p.step([s], images, proprio) for p, s in zip((flushed, exact), states, strict=True))
            np.testing.assert_allclose(a.actions, b.actions, atol=1e-6)
            states = [a.states[0], b.states[0]]
    finally:
        torch.set_flush_denormal(False)  # the flag is per thread: leave this one as other tests expect
