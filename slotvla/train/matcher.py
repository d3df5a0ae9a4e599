"""Hungarian matching of predicted slots to ground-truth objects, one frame at a time (DETR-style).

The paper aligns the N_S~ slots of each frame with its N_G < N_S~ annotated objects "via Hungarian
matching using box-based costs"; the costs are DETR's: L1 distance of (cx, cy, w, h) plus negative
generalised IoU. Two optional terms are off by default, since the paper names box costs only: an
objectness term (DETR's class cost), and a relevance term that, for task-relevant objects only, favours
the slots the task-aware filter already ranks high, so that the slot trained as "the soup" is the one
the filter keeps (docs/training.md has the A/B that moved kept cover with it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from slotvla.train.box_ops import cxcywh_to_xyxy, generalized_box_iou


@dataclass(frozen=True)
class MatcherConfig:
    """Weights of the matching cost terms (DETR's defaults for L1 and GIoU)."""

    cost_l1: float = 5.0
    cost_giou: float = 2.0
    cost_objectness: float = 0.0  # weight on -sigmoid(objectness logit); 0 = box costs only
    cost_relevance: float = 0.0  # weight on -sigmoid(relevance logit), task-relevant objects only

    def __post_init__(self) -> None:
        for name in ("cost_l1", "cost_giou", "cost_objectness", "cost_relevance"):
            if getattr(self, name) < 0:
                raise ValueError(f"MatcherConfig.{name} is {getattr(self, name)}, expected >= 0")
        if self.cost_l1 == 0 and self.cost_giou == 0 and self.cost_objectness == 0 and self.cost_relevance == 0:
            raise ValueError("MatcherConfig: every cost weight is 0, expected at least one > 0")


@dataclass(frozen=True)
class Matching:
    """Result of matching F frames of K slots against G (padded) ground-truth objects.

    gt_to_slot: (F, G) int64, the slot matched to each object, -1 where the object is absent/padding
        (or, if a frame has more objects than slots, where it was left out).
    slot_to_gt: (F, K) int64, the object matched to each slot, -1 for unmatched slots.
    """

    gt_to_slot: Tensor
    slot_to_gt: Tensor

    @property
    def slot_matched(self) -> Tensor:
        """(F, K) bool: slots matched to some object (objectness target 1)."""
        return self.slot_to_gt >= 0

    def pairs(self) -> tuple[Tensor, Tensor, Tensor]:
        """Matched pairs as three (P,) int64 tensors: frame index, slot index, object index."""
        frame, gt = torch.nonzero(self.gt_to_slot >= 0, as_tuple=True)
        return frame, self.gt_to_slot[frame, gt], gt


class HungarianMatcher:
    """Per-frame optimal assignment of slots to objects under MatcherConfig's cost."""

    def __init__(self, config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()

    def cost_matrix(
        self,
        pred_boxes: Tensor,
        gt_boxes: Tensor,
        objectness: Tensor | None = None,
        relevance: Tensor | None = None,
        gt_relevant: Tensor | None = None,
    ) -> Tensor:
        """Matching cost of one frame: pred (K, 4) and gt (G, 4) cx,cy,w,h, objectness and relevance
        logits (K,), gt_relevant (G,) bool -> (K, G)."""
        c = self.config
        cost = c.cost_l1 * torch.cdist(pred_boxes, gt_boxes, p=1)
        if c.cost_giou:
            giou = generalized_box_iou(cxcywh_to_xyxy(pred_boxes), cxcywh_to_xyxy(gt_boxes))  # (K, G)
            cost = cost - c.cost_giou * giou
        if c.cost_objectness and objectness is not None:
            cost = cost - c.cost_objectness * objectness.sigmoid()[:, None]
        if c.cost_relevance and relevance is not None and gt_relevant is not None:
            cost = cost - c.cost_relevance * relevance.sigmoid()[:, None] * gt_relevant.to(cost.dtype)[None, :]
        return cost

    @torch.no_grad()
    def __call__(
        self,
        pred_boxes: Tensor,  # (F, K, 4) cx, cy, w, h in [0, 1]
        gt_boxes: Tensor,  # (F, G, 4) cx, cy, w, h in [0, 1], padded
        gt_valid: Tensor,  # (F, G) bool: object present in that frame
        objectness: Tensor | None = None,  # (F, K) logits, used only if cost_objectness > 0
        relevance: Tensor | None = None,  # (F, K) filter logits, used only if cost_relevance > 0
        gt_relevant: Tensor | None = None,  # (F, G) bool task-relevant flags, with relevance
    ) -> Matching:
        """Match every frame independently; frames with no valid object match nothing."""
        if pred_boxes.dim() != 3 or pred_boxes.shape[-1] != 4:
            raise ValueError(f"pred_boxes has shape {tuple(pred_boxes.shape)}, expected (F, K, 4)")
        if gt_boxes.dim() != 3 or gt_boxes.shape[-1] != 4 or gt_boxes.shape[0] != pred_boxes.shape[0]:
            raise ValueError(f"gt_boxes has shape {tuple(gt_boxes.shape)}, expected ({pred_boxes.shape[0]}, G, 4)")
        if gt_valid.shape != gt_boxes.shape[:2]:
            raise ValueError(f"gt_valid has shape {tuple(gt_valid.shape)}, expected {tuple(gt_boxes.shape[:2])}")
        n_frames, n_slots, _ = pred_boxes.shape
        n_gt = gt_boxes.shape[1]
        pred = pred_boxes.detach().float().cpu()
        gt = gt_boxes.detach().float().cpu()
        valid = gt_valid.detach().bool().cpu()
        obj = objectness.detach().float().cpu() if objectness is not None else None
        if self.config.cost_relevance and (relevance is None or gt_relevant is None):
            raise ValueError("MatcherConfig.cost_relevance > 0 needs the relevance logits and gt_relevant flags")
        rel = relevance.detach().float().cpu() if relevance is not None else None
        gt_rel = gt_relevant.detach().bool().cpu() if gt_relevant is not None else None
        gt_to_slot = np.full((n_frames, n_gt), -1, dtype=np.int64)
        slot_to_gt = np.full((n_frames, n_slots), -1, dtype=np.int64)
        for f in range(n_frames):
            idx = torch.nonzero(valid[f], as_tuple=True)[0]
            if idx.numel() == 0:
                continue  # nothing visible: every slot is "no object"
            cost = self.cost_matrix(
                pred[f],
                gt[f, idx],
                None if obj is None else obj[f],
                None if rel is None else rel[f],
                None if gt_rel is None else gt_rel[f, idx],
            )  # (K, G_f)
            rows, cols = linear_sum_assignment(cost.numpy())
            gt_cols = idx.numpy()[cols]
            gt_to_slot[f, gt_cols] = rows
            slot_to_gt[f, rows] = gt_cols
        device = pred_boxes.device
        return Matching(torch.from_numpy(gt_to_slot).to(device), torch.from_numpy(slot_to_gt).to(device))
