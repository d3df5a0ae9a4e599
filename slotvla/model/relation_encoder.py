"""Relation-centric encoder: R_t = CAB(CAB(R~, V_t), S_t) with N_R learnable queries (paper sec. 3.4).

The first block conditions the queries on the dense patches (where things are, gripper included), the
second on the kept object slots (which objects matter), so each relation token can describe an
interaction such as gripper-bowl that no single slot holds.
"""

from __future__ import annotations

import torch
from torch import nn

from slotvla.model.attention import CrossAttentionBlock


class RelationEncoder(nn.Module):
    """N_R learnable queries -> relation tokens (B, N_R, d)."""

    def __init__(self, dim: int, heads: int, num_queries: int):
        super().__init__()
        self.queries = nn.Parameter(torch.randn(1, num_queries, dim) * dim**-0.5)
        self.visual = CrossAttentionBlock(dim, heads)
        self.object = CrossAttentionBlock(dim, heads)

    def forward(self, dense: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        """dense V_t (B, N, d), kept slots S_t (B, N_S, d) -> R_t (B, N_R, d)."""
        r = self.queries.repeat(dense.shape[0], 1, 1)  # a copy: views of parameters confuse the FLOP counter
        return self.object(self.visual(r, dense), slots)
