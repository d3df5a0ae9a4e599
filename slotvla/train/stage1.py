"""Stage 1: supervise the task-aware object-centric encoder with L_slot-enc (paper eq. L_slot-enc).

Trained: the visual encoder, the language embedding, slot attention, the slot heads and the task-aware
filter (`SlotVLA.stage1_modules`), less the pretrained towers (`SlotVLA.base_parameters`), which stay
frozen: with DINOv2 + SigLIP, stage 1 trains the projection after them and everything downstream.
Every frame of a window is matched to its objects by the Hungarian matcher; box, objectness, mask and
relevance losses are averaged over the window's frames, and the tracking loss contrasts slots across
its nearby frames.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from slotvla.model.slotvla import SlotVLA
from slotvla.train.losses import (
    Stage1Weights,
    box_losses,
    mask_loss,
    objectness_loss,
    relevance_loss,
    relevance_rank_loss,
    tracking_loss,
)
from slotvla.train.matcher import HungarianMatcher, Matching
from slotvla.train.window import camera_images, encode_instructions, run_window, slot_noise


def stage1_parameters(model: SlotVLA) -> list[nn.Parameter]:
    """The parameters stage 1 trains (and stage 2 then freezes)."""
    if model.cfg.variant == "dense":
        raise ValueError("variant 'dense' has no slots: it has no stage 1; train it with --stage 2")
    frozen = {id(p) for p in model.base_parameters()}
    return [p for m in model.stage1_modules() for p in m.parameters() if id(p) not in frozen]


def episode_groups(keys: list[str], device: torch.device) -> Tensor:
    """(B,) int64: windows cut from the same episode share a value (they are not each other's negatives)."""
    index: dict[str, int] = {}
    return torch.tensor([index.setdefault(k, len(index)) for k in keys], dtype=torch.long, device=device)


class Stage1Objective:
    """L_slot-enc on a batch of windows; returns each weighted term and their sum under "loss"."""

    def __init__(self, weights: Stage1Weights | None = None, matcher: HungarianMatcher | None = None) -> None:
        self.weights = weights or Stage1Weights()
        self.matcher = matcher or HungarianMatcher()

    def __call__(self, model: SlotVLA, batch: dict, device: torch.device) -> tuple[dict[str, Tensor], dict]:
        """batch: the dataset's collated window dict -> (losses, by-products for metrics)."""
        w = self.weights
        images = camera_images(model, batch["images"].to(device, non_blocking=True))  # (B, T, 1, 3, H, W)
        b, t = images.shape[:2]
        text = encode_instructions(model, list(batch["instruction"]), device)
        frames = run_window(model, images, text, slot_noise(model, b, device))
        boxes = torch.stack([f.heads.boxes for f in frames], 1).flatten(0, 1).float()  # (B*T, K, 4)
        obj = torch.stack([f.heads.objectness_logits for f in frames], 1).flatten(0, 1).float()  # (B*T, K)
        masks = torch.stack([f.heads.mask_logits for f in frames], 1).flatten(0, 1).float()  # (B*T, K, h, w)
        rel = torch.stack([f.relevance_logits for f in frames], 1).flatten(0, 1).float()  # (B*T, K)
        slots = torch.stack([f.slots for f in frames], 1)  # (B, T, K, d)

        gt_boxes = batch["boxes"].to(device).flatten(0, 1)  # (B*T, G, 4)
        gt_valid = batch["box_valid"].to(device).flatten(0, 1)  # (B*T, G)
        gt_masks = batch["masks"].to(device).flatten(0, 1)  # (B*T, G, H, W)
        gt_relevant = batch["relevant"].to(device).flatten(0, 1)  # (B*T, G)
        gt_ids = batch["instance_ids"].to(device).flatten(0, 1)  # (B*T, G)
        matching = self.matcher(boxes, gt_boxes, gt_valid, obj, rel, gt_relevant)

        l1, giou = box_losses(boxes, gt_boxes, matching)
        losses = {
            "loss_l1": w.l1 * l1,
            "loss_giou": w.giou * giou,
            "loss_objectness": w.objectness * objectness_loss(obj, matching),
            "loss_mask": w.mask * mask_loss(masks, gt_masks, matching),
            "loss_relevance": w.relevance
            * relevance_loss(rel, matching, gt_relevant, w.relevance_pos_weight, w.relevance_neg_weight),
        }
        if w.relevance_rank:
            losses["loss_relevance_rank"] = w.relevance_rank * relevance_rank_loss(rel, matching, gt_relevant)
        slot_ids = _slot_instance_ids(matching, gt_ids).view(b, t, -1)  # (B, T, K)
        groups = episode_groups(list(batch["episode_key"]), device)
        track = tracking_loss(slots, slot_ids, groups, w.track_temperature, w.track_max_frame_gap)
        losses["loss_track"] = w.track * track
        losses["loss"] = sum(losses.values())
        extras = {
            "matching": matching,
            "boxes": boxes.detach(),
            "gt_boxes": gt_boxes,
            "gt_relevant": gt_relevant,
            "relevance_logits": rel.detach(),
            "kept": torch.stack([f.kept for f in frames], 1).flatten(0, 1),
            "slot_ids": slot_ids,
        }
        return losses, extras


def _slot_instance_ids(matching: Matching, gt_ids: Tensor) -> Tensor:
    """(F, K) int64: the instance id of the object each slot is matched to, -1 for unmatched slots."""
    s2g = matching.slot_to_gt
    ids = torch.gather(gt_ids, 1, s2g.clamp(min=0))
    return torch.where(s2g >= 0, ids, torch.full_like(ids, -1))
