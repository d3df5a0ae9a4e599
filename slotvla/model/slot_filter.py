"""Task-aware slot filter: relevance of each slot to the instruction, then Top-k (paper sec. 3.3.2).

pi_t = Trans(BCA(S~'_t, P)): slots and instruction tokens attend to each other (bidirectional
cross-attention, as in GLIP), a transformer layer mixes the result, and a linear head gives one
relevance logit per slot. The N_S slots of highest relevance pass downstream.
"""

from __future__ import annotations

import torch
from torch import nn

from slotvla.model.attention import CrossAttentionBlock


class TaskAwareSlotFilter(nn.Module):
    """Scores K slots against the instruction and keeps the top `kept` of them."""

    def __init__(self, dim: int, heads: int, kept: int, enabled: bool = True):
        super().__init__()
        self.kept, self.enabled = kept, enabled
        self.slots_from_language = CrossAttentionBlock(dim, heads)
        self.language_from_slots = CrossAttentionBlock(dim, heads)
        self.trans = nn.TransformerEncoderLayer(dim, heads, dim * 4, dropout=0.0, batch_first=True, norm_first=True)
        self.score = nn.Linear(dim, 1)

    def relevance(self, slots: torch.Tensor, language: torch.Tensor, language_valid: torch.Tensor) -> torch.Tensor:
        """slots (B, K, d), language P (B, M, d), valid (B, M) bool -> relevance logits (B, K)."""
        pad = ~language_valid
        s = self.slots_from_language(slots, language, pad)  # both directions read the inputs,
        p = self.language_from_slots(language, slots)  # not each other's outputs
        k = slots.shape[1]
        joint_pad = torch.cat([pad.new_zeros(pad.shape[0], k), pad], dim=1)
        mixed = self.trans(torch.cat([s, p], dim=1), src_key_padding_mask=joint_pad)  # (B, K + M, d)
        return self.score(mixed[:, :k]).squeeze(-1)

    def select(self, relevance_logits: torch.Tensor) -> torch.Tensor:
        """Indices (B, N_S) of the kept slots, ascending so that slot identity keeps its order in time."""
        b, k = relevance_logits.shape
        if not self.enabled:
            return torch.arange(k, device=relevance_logits.device).expand(b, k)
        top = relevance_logits.topk(self.kept, dim=1).indices
        return top.sort(dim=1).values


def gather_slots(slots: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """slots (B, K, d), index (B, N_S) -> (B, N_S, d)."""
    return slots.gather(1, index.unsqueeze(-1).expand(-1, -1, slots.shape[-1]))
