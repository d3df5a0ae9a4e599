"""Stage-1 quality on held-out windows, the three figures the model card reports.

- relevant_box_iou: mean IoU between each task-relevant object's box and its matched slot's box;
- kept_cover_rate: fraction of frames whose N_S kept slots include every slot matched to a
  task-relevant object (the filter did not drop one);
- slot_persistence: fraction of object transitions t -> t+1 (the object visible in both frames)
  where the object stays matched to the same slot.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import torch
from torch import Tensor

from slotvla.model.slotvla import SlotVLA
from slotvla.train.box_ops import cxcywh_to_xyxy, paired_box_iou
from slotvla.train.matcher import Matching


@dataclass
class QualityCounts:
    """Running sums behind the three figures."""

    iou_sum: float = 0.0
    iou_n: int = 0
    cover_hits: int = 0
    cover_n: int = 0
    persist_hits: int = 0
    persist_n: int = 0

    def add(
        self,
        matching: Matching,
        boxes: Tensor,
        gt_boxes: Tensor,
        gt_relevant: Tensor,
        kept: Tensor,
        window: int,
    ) -> None:
        """Fold in one batch: F = B * T frames in window order; boxes (F, K, 4), kept (F, N_S)."""
        frame, slot, gt = matching.pairs()
        rel = gt_relevant[frame, gt].bool()
        if rel.any():
            iou = paired_box_iou(
                cxcywh_to_xyxy(boxes[frame, slot][rel].float()),
                cxcywh_to_xyxy(gt_boxes[frame, gt][rel].float()),
            )
            self.iou_sum += float(iou.sum())
            self.iou_n += int(rel.sum())
        n_frames, n_slots = matching.slot_to_gt.shape
        kept_mask = torch.zeros(n_frames, n_slots, dtype=torch.bool, device=kept.device)
        kept_mask.scatter_(1, kept, True)
        relevant_slot = torch.zeros_like(kept_mask)
        relevant_slot[frame[rel], slot[rel]] = True
        has_relevant = relevant_slot.any(1)
        covered = ~(relevant_slot & ~kept_mask).any(1)
        self.cover_hits += int((covered & has_relevant).sum())
        self.cover_n += int(has_relevant.sum())
        g2s = matching.gt_to_slot.view(-1, window, matching.gt_to_slot.shape[1])  # (B, T, G)
        both = (g2s[:, 1:] >= 0) & (g2s[:, :-1] >= 0)
        self.persist_hits += int(((g2s[:, 1:] == g2s[:, :-1]) & both).sum())
        self.persist_n += int(both.sum())

    def summary(self) -> dict[str, float | int]:
        """The three figures, with the counts they rest on."""

        def ratio(a: float, b: int) -> float:
            return a / b if b else float("nan")

        return {
            "relevant_box_iou": ratio(self.iou_sum, self.iou_n),
            "kept_cover_rate": ratio(self.cover_hits, self.cover_n),
            "slot_persistence": ratio(self.persist_hits, self.persist_n),
            "relevant_boxes": self.iou_n,
            "frames_with_relevant": self.cover_n,
            "transitions": self.persist_n,
        }


@torch.no_grad()
def stage1_quality(
    model: SlotVLA,
    objective: Callable[[SlotVLA, dict, torch.device], tuple[dict[str, Tensor], dict]],
    batches: Iterable[dict],
    device: torch.device,
    window: int,
) -> dict[str, float | int]:
    """Run the stage-1 objective in eval mode over `batches` and return the three figures."""
    was_training = model.training
    model.eval()
    counts = QualityCounts()
    try:
        for batch in batches:
            _, ex = objective(model, batch, device)
            counts.add(ex["matching"], ex["boxes"], ex["gt_boxes"], ex["gt_relevant"], ex["kept"], window)
    finally:
        model.train(was_training)
    return counts.summary()
