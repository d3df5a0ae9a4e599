"""Action decoding: a causal transformer over [S_t; R_t; P; o_t] that emits 7 action tokens greedily.

The decoder backbone is the project's own small transformer (`NativeDecoder`) or a Hugging Face
causal LM with LoRA (`slotvla.model.hf_decoder`); both take embeddings, not token ids. Positions
count valid tokens only, so an episode's result does not depend on how much padding its batch has.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from slotvla.model.config import DecoderConfig


class DecoderLayer(nn.Module):
    """Pre-norm causal self-attention and MLP, with an optional key/value cache."""

    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.heads = cfg.n_heads
        self.norm1 = nn.LayerNorm(cfg.d_model)
        self.qkv = nn.Linear(cfg.d_model, 3 * cfg.d_model)
        self.out = nn.Linear(cfg.d_model, cfg.d_model)
        self.norm2 = nn.LayerNorm(cfg.d_model)
        self.mlp = nn.Sequential(nn.Linear(cfg.d_model, cfg.d_ff), nn.GELU(), nn.Linear(cfg.d_ff, cfg.d_model))

    def forward(self, x, allowed, cache: tuple[torch.Tensor, torch.Tensor] | None):
        """x (B, L, D); allowed (B, 1, L, L_past + L) bool; cache (k, v) each (B, H, L_past, D/H)."""
        b, length, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, length, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        if cache is not None:
            k, v = torch.cat([cache[0], k], dim=2), torch.cat([cache[1], v], dim=2)
        att = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed)  # (B, H, L, D/H)
        x = x + self.out(att.transpose(1, 2).reshape(b, length, d))
        return x + self.mlp(self.norm2(x)), (k, v)


class NativeDecoder(nn.Module):
    """A small GPT-style decoder over input embeddings with learned absolute positions."""

    def __init__(self, cfg: DecoderConfig, max_positions: int):
        super().__init__()
        self.d_model = cfg.d_model
        self.pos = nn.Embedding(max_positions, cfg.d_model)
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, embeds, valid, positions, cache: dict[str, Any] | None):
        """embeds (B, L, D), valid (B, L_past + L) bool, positions (B, L) -> hidden (B, L, D), cache."""
        length = embeds.shape[1]
        total = valid.shape[1]
        past = total - length
        causal = torch.ones(length, total, dtype=torch.bool, device=embeds.device).tril(past)
        allowed = (causal[None] & valid[:, None, :]).unsqueeze(1)  # (B, 1, L, L_total)
        x = embeds + self.pos(positions)
        layers_cache = cache["layers"] if cache else [None] * len(self.layers)
        new_cache = []
        for layer, layer_cache in zip(self.layers, layers_cache, strict=True):
            x, kv = layer(x, allowed, layer_cache)
            new_cache.append(kv)
        return self.norm(x), {"layers": new_cache}


class ActionDecoder(nn.Module):
    """Teacher-forced logits for training and greedy decoding of `action_dim` tokens for inference."""

    def __init__(self, backbone: nn.Module, d_model: int, action_dim: int, bins: int):
        super().__init__()
        self.backbone, self.action_dim, self.bins = backbone, action_dim, bins
        # one embedding per (dimension, bin): the token fed back after dimension i is decoded
        self.action_embed = nn.Embedding(action_dim * bins, d_model)
        self.head = nn.Linear(d_model, action_dim * bins)

    def _logits(self, hidden: torch.Tensor, dims: torch.Tensor) -> torch.Tensor:
        """hidden (B, L, D), the action dimension each position predicts (L,) -> (B, L, bins)."""
        all_logits = self.head(hidden).view(*hidden.shape[:2], self.action_dim, self.bins)
        return all_logits[:, torch.arange(len(dims)), dims]

    def _embed_actions(self, bins: torch.Tensor, first_dim: int = 0) -> torch.Tensor:
        """bins (B, n) for dimensions first_dim.. -> (B, n, D)."""
        offsets = (torch.arange(bins.shape[1], device=bins.device) + first_dim) * self.bins
        return self.action_embed(bins + offsets)

    def forward(self, prefix: torch.Tensor, prefix_valid: torch.Tensor, target_bins: torch.Tensor) -> torch.Tensor:
        """Teacher forcing: prefix (B, L, D), valid (B, L), target bins (B, 7) -> logits (B, 7, bins)."""
        fed = self._embed_actions(target_bins[:, :-1])  # (B, 6, D)
        embeds = torch.cat([prefix, fed], dim=1)
        valid = torch.cat([prefix_valid, prefix_valid.new_ones(fed.shape[:2])], dim=1)
        positions = (valid.long().cumsum(1) - 1).clamp(min=0)
        hidden, _ = self.backbone(embeds, valid, positions, None)
        length = prefix.shape[1]
        out = hidden[:, length - 1 :]  # the last prefix token predicts dimension 0, and so on
        return self._logits(out, torch.arange(self.action_dim, device=prefix.device))

    def generate(self, prefix: torch.Tensor, prefix_valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Greedy decoding with a key/value cache -> bins (B, 7) int64, logits (B, 7, bins)."""
        positions = (prefix_valid.long().cumsum(1) - 1).clamp(min=0)
        hidden, cache = self.backbone(prefix, prefix_valid, positions, None)
        next_pos = positions[:, -1:] + 1  # the last prefix token is o_t, always valid
        valid = prefix_valid
        bins, logits = [], []
        h = hidden[:, -1:]
        for dim in range(self.action_dim):
            step_logits = self._logits(h, torch.tensor([dim], device=prefix.device))  # (B, 1, bins)
            token = step_logits.argmax(-1)  # (B, 1)
            bins.append(token)
            logits.append(step_logits)
            if dim + 1 == self.action_dim:
                break
            valid = torch.cat([valid, valid.new_ones(valid.shape[0], 1)], dim=1)
            h, cache = self.backbone(self._embed_actions(token, dim), valid, next_pos, cache)
            next_pos = next_pos + 1
        return torch.cat(bins, dim=1), torch.cat(logits, dim=1)
