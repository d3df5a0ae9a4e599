"""One greedy SlotVLA step on tensors: perceive, build the decoder prefix, decode the action bins.

The policy steps through it and FLOP accounting measures it, so what is counted is what is served.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from slotvla.model.slotvla import Perception, SlotVLA


@dataclass
class ModelStep:
    """The tensors one batched model step gives: greedy action bins and what the model perceived."""

    bins: torch.Tensor  # (B, 7) int64
    perception: Perception


def run_step(
    model: SlotVLA,
    images: torch.Tensor,
    start_slots: torch.Tensor | None,
    language: torch.Tensor,
    language_valid: torch.Tensor,
    proprio: torch.Tensor,
) -> ModelStep:
    """One policy step on tensors: images (B, n_cam, 3, H, W) in [0, 1], start slots (B, K, d) or None
    for dense, language (B, M, d) with valid (B, M), proprio (B, P) -> greedy action bins."""
    perception = model.perceive(images, start_slots, language, language_valid)
    prefix, valid = model.decoder_prefix(perception, language, language_valid, proprio)
    bins, _ = model.generate(prefix, valid)
    return ModelStep(bins=bins, perception=perception)
