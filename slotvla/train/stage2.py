"""Stage 2: train the relation encoder and the action decoder with cross-entropy over action bins.

Every stage-1 parameter is frozen (requires_grad off and those modules kept in eval mode, so nothing in
them can change); slots are carried across the window exactly as in stage 1 and at serving time. The
dense variant has no stage 1, so its stage 2 trains the whole network, as OpenVLA-style baselines do.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from slotvla.actions import ActionCodec
from slotvla.model.slotvla import SlotVLA
from slotvla.train.losses import action_loss
from slotvla.train.window import batch_draw, camera_images, encode_instructions, run_window, slot_noise


def frozen_modules(model: SlotVLA) -> list[nn.Module]:
    """The stage-1 modules that stage 2 leaves untouched (none for the dense variant)."""
    return [] if model.cfg.variant == "dense" else list(model.stage1_modules())


def stage2_parameters(model: SlotVLA) -> list[nn.Parameter]:
    """Everything outside the stage-1 modules and the pretrained bases: relation encoder, projections,
    the action decoder (of an LM decoder: its LoRA adapters and the action embedding and head)."""
    frozen = {id(p) for m in frozen_modules(model) for p in m.parameters()}
    frozen |= {id(p) for p in model.base_parameters()}
    return [p for p in model.parameters() if id(p) not in frozen]


def freeze_stage1(model: SlotVLA) -> None:
    """Turn off gradients of the stage-1 modules and hold them in eval mode (call after model.train())."""
    for m in frozen_modules(model):
        m.eval()
        for p in m.parameters():
            p.requires_grad_(False)


def corrupt_fed_bins(bins: Tensor, probability: float, n_bins: int) -> Tensor:
    """bins (..., 7) int64 -> a copy where each entry is, with `probability`, a uniformly random bin.

    Teacher forcing feeds the decoder the demo's earlier action tokens. The scripted expert's dimensions
    move together (a phase shows in all of them), so a decoder fed the true tokens learns to read the
    later dimensions, the gripper among them, off the earlier ones instead of off the observation, and
    greedy decoding then compounds its own first mistakes. Fed tokens that are sometimes noise make
    every dimension answerable from [S_t; R_t; P; o_t].
    """
    if probability <= 0:
        return bins
    noise = batch_draw(lambda shape: torch.randint(n_bins, shape, device=bins.device), bins.shape)
    fed_noise = batch_draw(lambda shape: torch.rand(shape, device=bins.device), bins.shape) < probability
    return torch.where(fed_noise, noise, bins)


class Stage2Objective:
    """Cross-entropy of the teacher-forced action logits at every frame of the window.

    `fed_token_noise`: the probability that a fed (teacher-forced) action token is replaced by a random
    bin while training; the loss always scores against the demo's own bins.
    """

    def __init__(self, codec: ActionCodec, fed_token_noise: float = 0.0) -> None:
        if not 0.0 <= fed_token_noise <= 1.0:
            raise ValueError(f"fed_token_noise is {fed_token_noise}, expected a probability in [0, 1]")
        self.codec = codec
        self.fed_token_noise = fed_token_noise

    def __call__(self, model: SlotVLA, batch: dict, device: torch.device) -> tuple[dict[str, Tensor], dict]:
        images = camera_images(model, batch["images"].to(device, non_blocking=True))  # (B, T, 1, 3, H, W)
        b = images.shape[0]
        bins = self.codec.to_bins(batch["actions"]).to(device)  # (B, T, 7) int64
        proprio = batch["proprio"].to(device).float()  # (B, T, P)
        text = encode_instructions(model, list(batch["instruction"]), device)
        frames = run_window(model, images, text, slot_noise(model, b, device))
        fed = corrupt_fed_bins(bins, self.fed_token_noise if model.training else 0.0, self.codec.bins)
        logits = []
        for i, p in enumerate(frames):
            prefix, valid = model.decoder_prefix(p, text.language, text.valid, proprio[:, i])
            logits.append(model.action_logits(prefix, valid, fed[:, i]))  # (B, 7, n_bins)
        logits_t = torch.stack(logits, 1)  # (B, T, 7, n_bins)
        loss = action_loss(logits_t, bins)
        with torch.no_grad():
            accuracy = (logits_t.argmax(-1) == bins).float().mean()
        return {"loss": loss, "loss_action": loss.detach()}, {"bin_accuracy": accuracy}
