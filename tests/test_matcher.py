"""The Hungarian matcher finds the cheapest assignment and copes with empty and padded frames."""

from __future__ import annotations

import itertools

import pytest
import torch

from slotvla.train.matcher import HungarianMatcher, MatcherConfig


def _random_boxes(*shape: int, generator: torch.Generator) -> torch.Tensor:
    cxcy = torch.rand(*shape, 2, generator=generator) * 0.6 + 0.2
    wh = torch.rand(*shape, 2, generator=generator) * 0.3 + 0.05
    return torch.cat([cxcy, wh], dim=-1)


def test_matcher_finds_the_brute_force_optimum():
    g = torch.Generator().manual_seed(0)
    matcher = HungarianMatcher()
    n_frames, n_slots, n_gt = 6, 5, 3
    pred = _random_boxes(n_frames, n_slots, generator=g)
    gt = _random_boxes(n_frames, n_gt, generator=g)
    m = matcher(pred, gt, torch.ones(n_frames, n_gt, dtype=torch.bool))
    for f in range(n_frames):
        cost = matcher.cost_matrix(pred[f], gt[f])  # (K, G)
        best = min(
            sum(cost[s, j].item() for j, s in enumerate(perm)) for perm in itertools.permutations(range(n_slots), n_gt)
        )
        got = sum(cost[m.gt_to_slot[f, j], j].item() for j in range(n_gt))
        assert got == pytest.approx(best, abs=1e-5)
        # the two views of the matching agree
        for j in range(n_gt):
            assert m.slot_to_gt[f, m.gt_to_slot[f, j]] == j
        assert int(m.slot_matched[f].sum()) == n_gt


def test_matcher_recovers_a_permutation_of_exact_boxes():
    g = torch.Generator().manual_seed(1)
    gt = _random_boxes(1, 4, generator=g)
    perm = torch.tensor([3, 0, 6, 2])  # object j sits in slot perm[j]
    pred = torch.full((1, 8, 4), 0.01)
    pred[0, perm] = gt[0]
    m = HungarianMatcher()(pred, gt, torch.ones(1, 4, dtype=torch.bool))
    assert m.gt_to_slot[0].tolist() == perm.tolist()


def test_frames_without_objects_and_padding_match_nothing():
    g = torch.Generator().manual_seed(2)
    pred = _random_boxes(3, 4, generator=g)
    gt = _random_boxes(3, 3, generator=g)
    valid = torch.tensor([[False, False, False], [True, False, True], [True, True, True]])
    m = HungarianMatcher()(pred, gt, valid)
    assert (m.gt_to_slot[0] == -1).all() and (m.slot_to_gt[0] == -1).all()
    assert m.gt_to_slot[1, 1] == -1
    assert (m.gt_to_slot[1, [0, 2]] >= 0).all()
    assert int(m.slot_matched[1].sum()) == 2
    frame, slot, obj = m.pairs()
    assert frame.tolist().count(0) == 0 and len(frame) == 5
    assert torch.equal(m.slot_to_gt[frame, slot], obj)


def test_all_frames_empty():
    m = HungarianMatcher()(torch.rand(2, 4, 4), torch.zeros(2, 0, 4), torch.zeros(2, 0, dtype=torch.bool))
    assert m.gt_to_slot.shape == (2, 0) and (m.slot_to_gt == -1).all()


def test_bad_shapes_and_config_are_named():
    with pytest.raises(ValueError, match="gt_valid"):
        HungarianMatcher()(torch.rand(2, 4, 4), torch.rand(2, 3, 4), torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="cost_l1"):
        MatcherConfig(cost_l1=-1.0)


def test_relevance_cost_gives_a_relevant_object_the_slot_the_filter_ranks_high():
    # two slots with the same box, two objects at that box: only object 0 is task-relevant
    pred = torch.tensor([[[0.5, 0.5, 0.2, 0.2], [0.5, 0.5, 0.2, 0.2], [0.1, 0.1, 0.05, 0.05]]])
    gt = torch.tensor([[[0.5, 0.5, 0.2, 0.2], [0.52, 0.5, 0.2, 0.2]]])
    valid = torch.ones(1, 2, dtype=torch.bool)
    relevant = torch.tensor([[True, False]])
    for high in (0, 1):  # the filter's favourite slot gets the relevant object, whichever it is
        relevance = torch.full((1, 3), -3.0)
        relevance[0, high] = 3.0
        m = HungarianMatcher(MatcherConfig(cost_relevance=2.0))(pred, gt, valid, None, relevance, relevant)
        assert m.gt_to_slot[0, 0].item() == high and m.gt_to_slot[0, 1].item() == 1 - high
    # off by default: the boxes alone decide, whatever the relevance says
    relevance = torch.tensor([[-3.0, 3.0, -3.0]])
    boxes_only = HungarianMatcher()(pred, gt, valid, None, relevance, relevant)
    assert boxes_only.gt_to_slot.tolist() == HungarianMatcher()(pred, gt, valid).gt_to_slot.tolist()
    with pytest.raises(ValueError, match="cost_relevance"):
        HungarianMatcher(MatcherConfig(cost_relevance=1.0))(pred, gt, valid)
    with pytest.raises(ValueError, match="cost_relevance"):
        MatcherConfig(cost_relevance=-1.0)
