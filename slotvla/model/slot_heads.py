"""Per-slot prediction heads supervised in stage 1: box, objectness and mask."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class SlotPredictions:
    """What the heads predict for K slots on a grid x grid feature map."""

    boxes: torch.Tensor  # (B, K, 4) cx, cy, w, h in [0, 1] of the upright image
    objectness_logits: torch.Tensor  # (B, K)
    mask_logits: torch.Tensor  # (B, K, grid, grid)


class SlotHeads(nn.Module):
    """Box MLP with a sigmoid, a linear objectness logit, and a mask as slot-token similarity."""

    def __init__(self, dim: int, grid: int):
        super().__init__()
        self.grid = grid
        self.box = nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, 4))
        self.objectness = nn.Linear(dim, 1)
        self.mask_query = nn.Linear(dim, dim)
        self.mask_key = nn.Linear(dim, dim)

    def forward(self, slots: torch.Tensor, dense: torch.Tensor) -> SlotPredictions:
        """slots (B, K, d), dense tokens of the first camera (B, grid^2, d)."""
        q, k = self.mask_query(slots), self.mask_key(dense)
        mask = torch.einsum("bkd,bnd->bkn", q, k) * q.shape[-1] ** -0.5  # (B, K, N)
        return SlotPredictions(
            boxes=self.box(slots).sigmoid(),
            objectness_logits=self.objectness(slots).squeeze(-1),
            mask_logits=mask.unflatten(-1, (self.grid, self.grid)),
        )
