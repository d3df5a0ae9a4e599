"""Slot attention with a GRU update (Locatello et al. 2020) and the paper's slot carryover.

At t = 0 slots start from a learned Gaussian, mu + sigma * noise; at t > 0 they start from the previous
step's final slots S~_{t-1}^{(T)} (paper eq. "slot carryover"), which keeps object identities stable.
"""

from __future__ import annotations

import torch
from torch import nn


class SlotAttention(nn.Module):
    """Refine K slots against N dense tokens for T iterations; returns final slots and attention."""

    def __init__(self, num_slots: int, dim: int, iters: int, mlp_hidden: int, eps: float = 1e-8):
        super().__init__()
        self.num_slots, self.dim, self.iters, self.eps = num_slots, dim, iters, eps
        self.scale = dim**-0.5
        # learned Gaussian initialisation (RandomInit of the paper), one mean and spread per slot
        self.mu = nn.Parameter(torch.randn(1, num_slots, dim) * dim**-0.5)
        self.log_sigma = nn.Parameter(torch.full((1, num_slots, dim), -1.0))
        self.norm_inputs = nn.LayerNorm(dim)
        self.norm_slots = nn.LayerNorm(dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.q = nn.Linear(dim, dim, bias=False)
        self.k = nn.Linear(dim, dim, bias=False)
        self.v = nn.Linear(dim, dim, bias=False)
        self.gru = nn.GRUCell(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, dim))

    def initial_slots(self, noise: torch.Tensor) -> torch.Tensor:
        """mu + sigma * noise for noise (B, K, d) ~ N(0, 1): the t = 0 slots."""
        return self.mu + self.log_sigma.exp() * noise

    def forward(self, inputs: torch.Tensor, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """inputs V_t (B, N, d), starting slots (B, K, d) -> final slots (B, K, d), attention (B, K, N).

        The attention returned is the last iteration's softmax over slots (each token's assignment).
        """
        b, k, d = slots.shape
        inputs = self.norm_inputs(inputs)
        keys, values = self.k(inputs), self.v(inputs)  # (B, N, d)
        attn = inputs.new_zeros(b, k, inputs.shape[1])
        for _ in range(self.iters):
            prev = slots
            q = self.q(self.norm_slots(slots))  # (B, K, d)
            logits = torch.einsum("bnd,bkd->bkn", keys, q) * self.scale  # (B, K, N)
            attn = logits.softmax(dim=1)  # slots compete for each token
            weights = attn / (attn.sum(dim=-1, keepdim=True) + self.eps)  # weighted mean over tokens
            updates = torch.einsum("bkn,bnd->bkd", weights, values)  # (B, K, d)
            slots = self.gru(updates.reshape(-1, d), prev.reshape(-1, d)).view(b, k, d)
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots, attn
