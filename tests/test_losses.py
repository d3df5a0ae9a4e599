"""Every stage-1 and stage-2 loss is minimal exactly where it should be and pushes the right way."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from slotvla.train.losses import (
    action_loss,
    box_losses,
    mask_loss,
    objectness_loss,
    relevance_loss,
    relevance_rank_loss,
    relevance_targets,
    tracking_loss,
)
from slotvla.train.matcher import HungarianMatcher, Matching


def _matching(slot_to_gt: list[list[int]], n_gt: int) -> Matching:
    s2g = torch.tensor(slot_to_gt)
    g2s = torch.full((s2g.shape[0], n_gt), -1, dtype=torch.long)
    for f, row in enumerate(slot_to_gt):
        for k, j in enumerate(row):
            if j >= 0:
                g2s[f, j] = k
    return Matching(g2s, s2g)


# two frames, 4 slots, 2 objects: frame 0 matches slot 1 -> obj 0, slot 3 -> obj 1; frame 1 has none
MATCH = _matching([[-1, 0, -1, 1], [-1, -1, -1, -1]], 2)
GT_BOXES = torch.tensor([[[0.3, 0.3, 0.2, 0.2], [0.7, 0.6, 0.1, 0.3]], [[0.5, 0.5, 0.1, 0.1]] * 2])


def test_box_losses_are_zero_at_the_targets_and_pull_towards_them():
    pred = torch.full((2, 4, 4), 0.5)
    pred[0, 1], pred[0, 3] = GT_BOXES[0, 0], GT_BOXES[0, 1]
    l1, giou = box_losses(pred, GT_BOXES, MATCH)
    assert l1.item() == pytest.approx(0.0, abs=1e-6) and giou.item() == pytest.approx(0.0, abs=1e-6)
    shifted = pred.clone()
    shifted[0, 1, 0] += 0.05  # slot 1's cx right of its object
    shifted.requires_grad_(True)
    l1, giou = box_losses(shifted, GT_BOXES, MATCH)
    assert l1.item() > 0 and giou.item() > 0
    (l1 + giou).backward()
    assert shifted.grad[0, 1, 0] > 0  # descent moves cx back left
    # unmatched slots and the empty frame get no box gradient
    assert shifted.grad[0, [0, 2]].abs().sum() == 0 and shifted.grad[1].abs().sum() == 0


def test_box_losses_with_nothing_matched_are_zero_and_differentiable():
    pred = torch.rand(2, 4, 4, requires_grad=True)
    empty = _matching([[-1] * 4] * 2, 2)
    l1, giou = box_losses(pred, GT_BOXES, empty)
    (l1 + giou).backward()
    assert l1.item() == 0 and giou.item() == 0 and pred.grad is not None


def test_objectness_targets_matched_one_rest_zero():
    target = MATCH.slot_matched.float()
    right = (target * 2 - 1) * 20  # confident and right
    assert objectness_loss(right, MATCH).item() < 1e-6
    wrong = -right
    assert objectness_loss(wrong, MATCH).item() > 10
    logits = torch.zeros(2, 4, requires_grad=True)
    objectness_loss(logits, MATCH).backward()
    assert (logits.grad[target.bool()] < 0).all()  # raise matched
    assert (logits.grad[~target.bool()] > 0).all()  # lower the rest, the empty frame included


def test_mask_loss_minimal_at_the_pooled_target():
    masks = torch.zeros(2, 2, 8, 8, dtype=torch.bool)
    order = [(0, 0), (1, 1), (0, 1)]
    for i in range(4):
        for j in range(4):  # 1 to 3 of each 2x2 cell's pixels: pooled targets strictly inside (0, 1)
            for n, (di, dj) in enumerate(order):
                if n < 1 + (i + j) % 3:
                    masks[0, 0, 2 * i + di, 2 * j + dj] = True
                if n < 1 + (i + 2 * j) % 3:
                    masks[0, 1, 2 * i + di, 2 * j + dj] = True
    target = F.adaptive_avg_pool2d(masks.float(), (4, 4))  # (2, 2, 4, 4)
    assert ((target[0] > 0) & (target[0] < 1)).all()
    logits = torch.zeros(2, 4, 4, 4)
    logits[0, 1] = torch.logit(target[0, 0])
    logits[0, 3] = torch.logit(target[0, 1])
    best = mask_loss(logits, masks, MATCH)
    for slot in (1, 3):
        for delta in (-0.3, 0.3):
            moved = logits.clone()
            moved[0, slot] += delta
            assert mask_loss(moved, masks, MATCH) > best
    # unmatched slots do not count
    moved = logits.clone()
    moved[0, 0] += 5.0
    assert mask_loss(moved, masks, MATCH) == best
    full = torch.zeros(2, 2, 8, 8, dtype=torch.bool)
    full[0, 0, :4, :4] = True  # whole cells: pooled targets are exactly 0 or 1
    x = torch.zeros(2, 4, 4, 4, requires_grad=True)
    mask_loss(x, full, MATCH).backward()
    inside = torch.zeros(4, 4, dtype=torch.bool)
    inside[:2, :2] = True
    assert (x.grad[0, 1][inside] < 0).all() and (x.grad[0, 1][~inside] > 0).all()


def test_relevance_weights_positives_twice():
    relevant = torch.tensor([[True, False], [False, False]])
    target = relevance_targets(MATCH, relevant)
    assert target.tolist() == [[0, 1, 0, 0], [0, 0, 0, 0]]  # slot 3 is matched but irrelevant
    logits = torch.zeros(2, 4, requires_grad=True)
    loss = relevance_loss(logits, MATCH, relevant)
    assert loss.item() == pytest.approx(math.log(2) * (2 + 7) / 8, rel=1e-5)
    loss.backward()
    assert logits.grad[0, 1] < 0 and (logits.grad.flatten()[[0, 2, 3, 4, 5, 6, 7]] > 0).all()
    assert logits.grad[0, 1].abs() == pytest.approx(2 * logits.grad[0, 0].abs().item(), rel=1e-6)
    assert relevance_loss((target * 2 - 1) * 20, MATCH, relevant).item() < 1e-6


def test_relevance_rank_loss_scores_the_order_the_filter_keeps_by():
    # frame 0: slots 1 and 3 relevant; frame 1 has no object, so it adds nothing
    relevant = torch.tensor([[True, True], [False, False]])
    logits = torch.zeros(2, 4, requires_grad=True)
    loss = relevance_rank_loss(logits, MATCH, relevant)
    # each relevant slot against the two other-than-relevant slots: -log(1 / 3)
    assert loss.item() == pytest.approx(math.log(3), rel=1e-6)
    loss.backward()
    g = logits.grad
    assert g[0, 1] < 0 and g[0, 3] < 0 and g[0, 0] > 0 and g[0, 2] > 0  # relevant up, the rest down
    assert (g[1] == 0).all()
    # the same BCE can leave a wrong order that this loss sees: an irrelevant slot above a relevant one
    right = torch.tensor([[-4.0, 3.0, -4.0, 2.0], [0.0] * 4])
    wrong = torch.tensor([[2.5, 3.0, -4.0, 2.0], [0.0] * 4])
    assert relevance_rank_loss(wrong, MATCH, relevant) > 10 * relevance_rank_loss(right, MATCH, relevant)
    none = relevance_rank_loss(logits, MATCH, torch.zeros(2, 2, dtype=torch.bool))
    assert none.item() == 0.0 and none.requires_grad


def _tracking_inputs():
    # 3 windows x 3 frames x 3 slots x 4 dims; windows 0 and 1 are the same episode, window 2 another
    ids = torch.tensor(
        [
            [[0, 1, -1], [1, 0, -1], [0, 1, -1]],  # objects swap slots at frame 1
            [[0, -1, 1], [0, -1, 1], [0, -1, 1]],
            [[5, -1, -1], [5, -1, -1], [5, -1, -1]],
        ]
    )
    group = torch.tensor([0, 0, 1])
    basis = torch.eye(4)
    slots = torch.zeros(3, 3, 3, 4)
    for b in range(3):
        for t in range(3):
            for k in range(3):
                i = int(ids[b, t, k])
                slots[b, t, k] = basis[{0: 0, 1: 1, 5: 2}.get(i, 3)]  # one direction per object
    return slots, ids, group


def test_tracking_loss_is_near_zero_when_identities_separate():
    slots, ids, group = _tracking_inputs()
    # objects 0/1 of windows 0 and 1 share directions: same episode, so they are not negatives
    loss = tracking_loss(slots, ids, group, temperature=0.05)
    assert loss.item() < 1e-6
    # without the episode grouping, window 1's objects become negatives of window 0's: loss rises
    assert tracking_loss(slots, ids, None, temperature=0.05).item() > 0.5


def test_tracking_loss_rises_when_an_object_looks_like_another():
    slots, ids, group = _tracking_inputs()
    base = tracking_loss(slots, ids, group, temperature=0.1)
    confused = slots.clone()
    confused[0, 1, 0] = slots[0, 0, 0]  # frame 1's object-1 slot now looks like object 0
    assert tracking_loss(confused, ids, group, temperature=0.1) > base + 0.5
    # unmatched slots are not part of the loss
    noisy = slots.clone()
    noisy[:, :, 2] = torch.randn(3, 3, 4)
    noisy[1, :, 2] = slots[1, :, 2]  # (window 1's slot 2 is matched)
    assert torch.allclose(tracking_loss(noisy, ids, group, temperature=0.1), base)


def test_tracking_loss_gradient_pulls_positives_together_and_pushes_others_apart():
    slots, ids, group = _tracking_inputs()
    x = slots.clone()
    x[0, 1, 1] = F.normalize(torch.tensor([0.6, 0.8, 0.0, 0.0]), dim=0)  # object 0 leaning to object 1
    x.requires_grad_(True)
    tracking_loss(x, ids, group, temperature=0.1).backward()
    g = x.grad[0, 1, 1]
    assert g[0] < 0  # descent increases the object-0 direction
    assert g[1] > 0  # and decreases the object-1 direction


def test_tracking_temperature_and_gap_are_configurable():
    slots, ids, group = _tracking_inputs()
    slots = slots + 0.3 * torch.randn(slots.shape, generator=torch.Generator().manual_seed(0))
    a = tracking_loss(slots, ids, group, temperature=0.1)
    b = tracking_loss(slots, ids, group, temperature=1.0)
    c = tracking_loss(slots, ids, group, temperature=0.1, max_frame_gap=2)
    assert a != b and a != c
    with pytest.raises(ValueError, match="temperature"):
        tracking_loss(slots, ids, group, temperature=0.0)


def test_tracking_loss_with_no_positive_is_zero():
    slots = torch.randn(2, 1, 3, 4, requires_grad=True)  # single frames: no nearby frame
    ids = torch.tensor([[[0, 1, -1]], [[0, -1, -1]]])
    loss = tracking_loss(slots, ids)
    loss.backward()
    assert loss.item() == 0


def test_action_loss_minimal_at_the_target_bins():
    bins = torch.tensor([[3, 0, 255, 128, 7, 9, 1]])
    logits = F.one_hot(bins, 256).float() * 30
    assert action_loss(logits, bins).item() < 1e-6
    x = torch.zeros(1, 7, 256, requires_grad=True)
    loss = action_loss(x, bins)
    assert loss.item() == pytest.approx(math.log(256), rel=1e-6)
    loss.backward()
    assert (x.grad[0, torch.arange(7), bins[0]] < 0).all()
    assert (x.grad.sum(-1).abs() < 1e-6).all()  # the rest rise exactly as much as the target falls


def test_losses_compose_with_the_matcher_on_a_window():
    g = torch.Generator().manual_seed(0)
    gt = torch.rand(6, 3, 4, generator=g) * 0.4 + 0.1
    pred = torch.rand(6, 5, 4, generator=g, requires_grad=True)
    valid = torch.ones(6, 3, dtype=torch.bool)
    valid[2] = False
    m = HungarianMatcher()(pred, gt, valid)
    l1, giou = box_losses(pred, gt, m)
    (l1 + giou).backward()
    assert pred.grad[2].abs().sum() == 0 and pred.grad.abs().sum() > 0
