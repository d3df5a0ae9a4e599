"""The paper's training objectives as pure functions on tensors (section "Objective Functions").

Stage 1 (L_slot-enc = l_box L_box + l_obj L_obj + l_seg L_seg + l_track L_track + l_int L_int) is
computed on F frames that were matched to their objects by `slotvla.train.matcher`; stage 2 is the
cross-entropy over action bins. Every function returns a scalar that is 0-valued (not NaN) when there
is nothing to supervise, e.g. a batch whose frames show no object.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from slotvla.train.box_ops import cxcywh_to_xyxy, paired_generalized_box_iou
from slotvla.train.matcher import Matching


def _zero(like: Tensor) -> Tensor:
    """A scalar 0 that stays in the autograd graph of `like` (DDP wants every output used)."""
    return like.sum() * 0.0


def box_losses(pred_boxes: Tensor, gt_boxes: Tensor, matching: Matching) -> tuple[Tensor, Tensor]:
    """DETR's box loss terms over matched pairs: (mean L1 over coordinates' sum, mean 1 - GIoU).

    pred_boxes (F, K, 4), gt_boxes (F, G, 4), both cx, cy, w, h; both terms are averaged over the
    number of matched boxes, as DETR normalises by the number of objects.
    """
    frame, slot, gt = matching.pairs()
    if frame.numel() == 0:
        return _zero(pred_boxes), _zero(pred_boxes)
    p = pred_boxes[frame, slot]  # (P, 4)
    g = gt_boxes[frame, gt].to(p.dtype)  # (P, 4)
    l1 = (p - g).abs().sum(-1).mean()
    giou = (1.0 - paired_generalized_box_iou(cxcywh_to_xyxy(p), cxcywh_to_xyxy(g))).mean()
    return l1, giou


def objectness_loss(objectness_logits: Tensor, matching: Matching) -> Tensor:
    """BCE with target 1 for matched slots and 0 for the rest; objectness_logits (F, K)."""
    target = matching.slot_matched.to(objectness_logits.dtype)
    return F.binary_cross_entropy_with_logits(objectness_logits, target)


def mask_loss(mask_logits: Tensor, gt_masks: Tensor, matching: Matching) -> Tensor:
    """Pixel-wise BCE between matched slots' mask logits and their objects' instance masks.

    mask_logits (F, K, h, w) live on the feature grid (16x16 for the tiny preset); gt_masks
    (F, G, H, W) bool at image resolution are area-averaged down to (h, w), so each target pixel is
    the fraction of the cell the object covers and the loss is minimal where sigmoid(logit) equals it.
    """
    frame, slot, gt = matching.pairs()
    if frame.numel() == 0:
        return _zero(mask_logits)
    logits = mask_logits[frame, slot]  # (P, h, w)
    target = gt_masks[frame, gt].to(logits.dtype)  # (P, H, W)
    if target.shape[-2:] != logits.shape[-2:]:
        target = F.adaptive_avg_pool2d(target[:, None], logits.shape[-2:])[:, 0]  # (P, h, w)
    return F.binary_cross_entropy_with_logits(logits, target)


def relevance_targets(matching: Matching, gt_relevant: Tensor) -> Tensor:
    """(F, K) float: 1 for slots matched to a task-relevant object, 0 for other and unmatched slots."""
    slot_to_gt = matching.slot_to_gt
    rel = torch.gather(gt_relevant.bool(), 1, slot_to_gt.clamp(min=0))  # (F, K)
    return (rel & (slot_to_gt >= 0)).float()


def relevance_loss(
    relevance_logits: Tensor,
    matching: Matching,
    gt_relevant: Tensor,
    pos_weight: float = 2.0,
    neg_weight: float = 1.0,
) -> Tensor:
    """The paper's class-imbalanced BCE L_int: w(1) = 2, w(0) = 1, averaged over all F * K slots.

    relevance_logits (F, K); gt_relevant (F, G) bool task-relevant flag per object.
    """
    target = relevance_targets(matching, gt_relevant).to(relevance_logits.dtype)
    weight = target * pos_weight + (1 - target) * neg_weight
    return F.binary_cross_entropy_with_logits(relevance_logits, target, weight=weight)


def relevance_rank_loss(relevance_logits: Tensor, matching: Matching, gt_relevant: Tensor) -> Tensor:
    """Top-k ranking of the filter: each relevant slot's logit against every other slot of its frame.

    The filter keeps the N_S slots of highest relevance, so what matters is the order, which the
    per-slot BCE of `relevance_loss` scores only indirectly. For every slot r matched to a
    task-relevant object this is -log(e^l_r / (e^l_r + sum_j e^l_j)) over the frame's slots j that
    are not relevant (softmax cross-entropy with the other relevant slots left out), averaged over
    those slots; 0 for a batch with no relevant object. relevance_logits (F, K); gt_relevant (F, G).
    """
    target = relevance_targets(matching, gt_relevant).bool()  # (F, K)
    if not target.any():
        return _zero(relevance_logits)
    others = relevance_logits.float().masked_fill(target, float("-inf"))
    lse = torch.logsumexp(others, dim=1, keepdim=True)  # (F, 1); -inf when every slot is relevant
    per_slot = F.softplus(lse - relevance_logits.float())  # (F, K)
    return per_slot[target].mean()


def tracking_loss(
    slots: Tensor,  # (B, T, K, d) final slots S~_t^(T) of B windows of T frames
    slot_ids: Tensor,  # (B, T, K) int64 object identity of each slot, -1 for unmatched
    window_group: Tensor | None = None,  # (B,) int64: windows of the same episode share a value
    temperature: float = 0.1,
    max_frame_gap: int = 1,
) -> Tensor:
    """The paper's contrastive tracking loss (eq. contrastive_loss_short), cosine similarity.

    For every matched slot (i, t), positives are the slots matched to the same object in the other
    frames of its window at most `max_frame_gap` apart ("nearby frames"); negatives are the matched
    slots of other objects in those nearby frames (the same frame included) and every matched slot
    of other episodes. Slots in another window of the same episode are neither (the same object may
    sit there under another slot). Anchors with no positive are skipped; the loss is the mean over
    anchors of -log(sum_pos exp(sim/tau) / sum_{pos u neg} exp(sim/tau)).
    """
    if temperature <= 0:
        raise ValueError(f"tracking temperature is {temperature}, expected > 0")
    b, t, k, d = slots.shape
    if slot_ids.shape != (b, t, k):
        raise ValueError(f"slot_ids has shape {tuple(slot_ids.shape)}, expected {(b, t, k)}")
    group = torch.arange(b, device=slots.device) if window_group is None else window_group.to(slots.device)
    matched = slot_ids.reshape(-1) >= 0  # (B*T*K,)
    if int(matched.sum()) < 2:
        return _zero(slots)
    z = F.normalize(slots.reshape(-1, d)[matched].float(), dim=-1)  # (M, d)
    ids = slot_ids.reshape(-1)[matched]
    win = torch.arange(b, device=slots.device)[:, None, None].expand(b, t, k).reshape(-1)[matched]
    frame = torch.arange(t, device=slots.device)[None, :, None].expand(b, t, k).reshape(-1)[matched]
    grp = group[win]
    sim = z @ z.T / temperature  # (M, M)
    same_ep = grp[:, None] == grp[None, :]
    same_win = win[:, None] == win[None, :]
    same_id = ids[:, None] == ids[None, :]
    near = (frame[:, None] - frame[None, :]).abs() <= max_frame_gap
    not_self = ~torch.eye(z.shape[0], dtype=torch.bool, device=z.device)
    pos = same_win & same_id & near & not_self
    neg = ~same_ep | (same_win & ~same_id & near)
    has_pos = pos.any(1)
    if not bool(has_pos.any()):
        return _zero(slots)
    very_neg = torch.finfo(sim.dtype).min
    log_num = torch.logsumexp(sim.masked_fill(~pos, very_neg), dim=1)
    log_den = torch.logsumexp(sim.masked_fill(~(pos | neg), very_neg), dim=1)
    return (log_den - log_num)[has_pos].mean().to(slots.dtype)


def action_loss(action_logits: Tensor, action_bins: Tensor) -> Tensor:
    """Stage-2 cross-entropy over action bins: logits (..., 7, n_bins), target bins (..., 7) int64."""
    n_bins = action_logits.shape[-1]
    return F.cross_entropy(action_logits.reshape(-1, n_bins).float(), action_bins.reshape(-1))


@dataclass(frozen=True)
class Stage1Weights:
    """The lambdas of L_slot-enc and L_slot-attn (DETR's 5 / 2 for the box terms)."""

    l1: float = 5.0
    giou: float = 2.0
    objectness: float = 1.0
    mask: float = 1.0
    track: float = 1.0
    relevance: float = 1.0
    relevance_rank: float = 0.0  # relevance_rank_loss; 0 leaves the paper's BCE alone
    track_temperature: float = 0.1
    track_max_frame_gap: int = 1
    relevance_pos_weight: float = 2.0
    relevance_neg_weight: float = 1.0

    def __post_init__(self) -> None:
        for name in ("l1", "giou", "objectness", "mask", "track", "relevance", "relevance_rank"):
            if getattr(self, name) < 0:
                raise ValueError(f"Stage1Weights.{name} is {getattr(self, name)}, expected >= 0")
        if self.track_temperature <= 0:
            raise ValueError(f"Stage1Weights.track_temperature is {self.track_temperature}, expected > 0")
        if self.track_max_frame_gap < 1:
            raise ValueError(f"Stage1Weights.track_max_frame_gap is {self.track_max_frame_gap}, expected >= 1")
