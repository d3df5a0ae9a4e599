"""Run a SlotVLA model over a window of consecutive frames exactly as the policy steps an episode.

Frame 0 starts from mu + sigma * noise (RandomInit); each later frame starts from the previous
frame's final slots when carryover is on (paper eq. "slot carryover"), or again from the same noise
when it is off, which is what `SlotVLAPolicy` does at serving time. Gradients flow through the
carried slots, so stage 1 trains the carryover as it is used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import Tensor

from slotvla.model.slotvla import Perception, SlotVLA


@dataclass
class EncodedInstructions:
    """P (B, M, d) and its validity (B, M) for a batch of instructions."""

    language: Tensor
    valid: Tensor


def encode_instructions(model: SlotVLA, instructions: list[str], device: torch.device) -> EncodedInstructions:
    """Tokenize with the model's tokenizer and embed: the policy's `new_episode` does the same."""
    ids, valid = model.tokenizer.batch(instructions)
    ids, valid = ids.to(device), valid.to(device)
    return EncodedInstructions(model.encode_language(ids), valid)


def camera_images(model: SlotVLA, images: Tensor) -> Tensor:
    """Dataset images (B, T, 3, H, W) -> model input (B, T, n_cam = 1, 3, H, W), checking the size."""
    cfg = model.cfg
    if len(cfg.cameras) != 1:
        raise ValueError(f"training reads one camera per frame; the model expects cameras {list(cfg.cameras)}")
    if images.dim() != 5 or images.shape[2] != 3 or images.shape[-1] != cfg.image_size:
        raise ValueError(
            f"images have shape {tuple(images.shape)}, expected (B, T, 3, {cfg.image_size}, {cfg.image_size})"
        )
    return images.unsqueeze(2)


def run_window(
    model: SlotVLA,
    images: Tensor,  # (B, T, n_cam, 3, H, W) in [0, 1]
    text: EncodedInstructions,
    noise: Tensor | None,  # (B, K, d) ~ N(0, 1); None for the dense variant
) -> list[Perception]:
    """One Perception per frame of the window, slots carried (or not) as the config says."""
    start = None if noise is None else model.initial_slots(noise)
    out = []
    for t in range(images.shape[1]):
        p = model.perceive(images[:, t], start, text.language, text.valid)
        out.append(p)
        if noise is not None:
            start = p.slots if model.cfg.carryover else model.initial_slots(noise)
    return out


def step_share() -> tuple[int, int]:
    """(rank, world): which share of the step's batch this process trains; (0, 1) in one process."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def batch_draw(
    draw: Callable[[tuple[int, ...]], Tensor], shape: tuple[int, ...], share: tuple[int, int] | None = None
) -> Tensor:
    """`draw(shape)` for this process's B = shape[0] rows of a step whose batch is split over processes.

    Every rank draws the rows of the whole step, B x world, from its copy of the global generator
    (the copies start from one seed and draw alike, so they stay in step) and keeps its own slice: a
    step split over processes draws what one process draws for the whole batch, where drawing B rows
    on each rank would give every share the same noise. `share`: (rank, world), default `step_share()`.
    """
    rank, world = share or step_share()
    b = shape[0]
    return draw((b * world, *shape[1:]))[rank * b : (rank + 1) * b]


def slot_noise(model: SlotVLA, batch: int, device: torch.device) -> Tensor | None:
    """(B, K, d) standard normal draws from the global generator (saved with the training state)."""
    if model.cfg.variant == "dense":
        return None
    return batch_draw(torch.randn, (batch, model.cfg.num_slots, model.cfg.d_model)).to(device)
