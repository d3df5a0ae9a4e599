"""The cross-attention block (CAB) shared by the slot filter and the relation encoder."""

from __future__ import annotations

import torch
from torch import nn


class CrossAttentionBlock(nn.Module):
    """Pre-norm multi-head cross-attention then a feed-forward layer, both residual.

    queries (B, Q, d) attend to context (B, C, d); `context_pad` (B, C) is True where context is padding.
    """

    def __init__(self, dim: int, heads: int, ff_mult: int = 4):
        super().__init__()
        self.norm_q = nn.LayerNorm(dim)
        self.norm_ctx = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm_ff = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, dim * ff_mult), nn.GELU(), nn.Linear(dim * ff_mult, dim))

    def forward(self, queries: torch.Tensor, context: torch.Tensor, context_pad: torch.Tensor | None = None):
        ctx = self.norm_ctx(context)
        out, _ = self.attn(self.norm_q(queries), ctx, ctx, key_padding_mask=context_pad, need_weights=False)
        x = queries + out
        return x + self.ff(self.norm_ff(x))  # (B, Q, d)
