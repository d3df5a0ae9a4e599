"""Action normalisation and 256-bin tokenisation, and the offline instruction tokenizer."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from slotvla.actions import ActionCodec, percentiles
from slotvla.model.tokenizer import BOS_ID, InstructionTokenizer


def test_bins_round_trip_within_half_a_bin():
    q01, q99 = (-0.5, -0.5, -0.5, -0.2, -0.2, -0.2, -1.0), (0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 1.0)
    codec = ActionCodec(q01, q99, 256)
    actions = torch.tensor([[0.1, -0.3, 0.49, 0.0, 0.19, -0.19, 1.0], [-0.5, 0.5, 0.0, 0.2, -0.2, 0.05, -1.0]])
    back = codec.from_bins(codec.to_bins(actions))
    half_bin = (torch.tensor(q99) - torch.tensor(q01)) / 256
    assert torch.all((back[:, :6] - actions[:, :6]).abs() <= half_bin[:6] + 1e-6)
    assert back[0, 6] > 0.99 and back[1, 6] < -0.99  # gripper keeps its sign


def test_out_of_range_actions_clip_to_the_end_bins():
    codec = ActionCodec((-1.0,) * 7, (1.0,) * 7)
    bins = codec.to_bins(torch.tensor([[5.0, -5.0, 0, 0, 0, 0, 1.0]]))
    assert bins[0, 0] == 255 and bins[0, 1] == 0


def test_percentiles_leave_gripper_alone_and_widen_constant_dims():
    rng = np.random.default_rng(0)
    actions = np.column_stack([rng.normal(size=(1000, 5)), np.zeros(1000), np.sign(rng.normal(size=1000))])
    q01, q99 = percentiles(actions)
    assert q01[-1] == -1.0 and q99[-1] == 1.0
    assert q99[5] - q01[5] == pytest.approx(1.0)
    assert q01[0] == pytest.approx(np.quantile(actions[:, 0], 0.01))


def test_tokenizer_is_deterministic_and_bounded():
    tok = InstructionTokenizer(4096, 16)
    ids = tok.encode("Put the bowl on the plate.")
    assert ids[0] == BOS_ID and len(ids) == 1 + 7  # six words and the full stop
    assert ids == tok.encode("put the BOWL on the plate .")
    assert all(0 < i < 4096 for i in ids)
    with pytest.raises(ValueError, match="at most 16"):
        tok.encode("word " * 20)
    with pytest.raises(ValueError, match="instruction is empty"):
        tok.encode("")
