"""Token and FLOP accounting, measured by running one real policy step under torch's FLOP counter.

The counter counts 2 FLOPs per multiply-accumulate of every matmul and convolution, so
GMACs = GFLOPs / 2. The paper's 2,112 "GFLOPs" for OpenVLA matches a MAC count; compare its numbers
with `gmacs_per_step`. The `paper` preset is built on the meta device, so no weights are allocated.
"""

from __future__ import annotations

from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from slotvla.model.config import ModelConfig, preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.model.step import run_step


# no_grad, not inference_mode: the FLOP counter's module tracker hooks autograd on module inputs.
@torch.no_grad()
def measure_step_flops(model: SlotVLA, device: torch.device | str = "cpu", language_tokens: int | None = None) -> int:
    """FLOPs of one step at batch 1, steady state (carried slots), with `language_tokens` instruction
    tokens (default: the config's accounting_language_tokens): encoder, slots, filter, relations and
    greedy decoding of all action tokens with a key/value cache."""
    cfg = model.cfg
    m = language_tokens or cfg.accounting_language_tokens
    dev = torch.device(device)
    images = torch.zeros(1, len(cfg.cameras), 3, cfg.image_size, cfg.image_size, device=dev)
    ids = torch.ones(1, m, dtype=torch.long, device=dev)
    valid = torch.ones(1, m, dtype=torch.bool, device=dev)
    proprio = torch.zeros(1, cfg.proprio_dim, device=dev)
    was_training = model.training
    model.eval()
    with FlopCounterMode(display=False) as counter:
        language = model.encode_language(ids)
        start = None
        if cfg.variant != "dense":
            start = model.initial_slots(torch.zeros(1, cfg.num_slots, cfg.d_model, device=dev))
        run_step(model, images, start, language, valid, proprio)
    model.train(was_training)
    return int(counter.get_total_flops())


def meta_model(cfg: ModelConfig) -> SlotVLA:
    """The network built on the meta device: shapes and FLOPs without memory."""
    with torch.device("meta"):
        return SlotVLA(cfg)


def model_report(model: SlotVLA, device: torch.device | str = "cpu") -> dict[str, Any]:
    """The `slotvla info --json` object for a built model."""
    cfg = model.cfg
    flops = measure_step_flops(model, device)
    return {
        "variant": cfg.variant,
        "preset": cfg.preset,
        "params": sum(p.numel() for p in model.parameters()),
        "visual_tokens_per_step": cfg.visual_tokens_per_step,
        "object_tokens": cfg.object_tokens,
        "relation_tokens": cfg.relation_tokens,
        "dense_tokens": cfg.dense_tokens,
        "language_tokens": cfg.accounting_language_tokens,
        "decoder_tokens_per_step": cfg.visual_tokens_per_step + cfg.accounting_language_tokens + 1 + cfg.action_dim - 1,
        "gmacs_per_step": round(flops / 2e9, 6),
        "gflops_per_step": round(flops / 1e9, 6),
        "flops_counting": "FlopCounterMode: 2 FLOPs per multiply-accumulate; gmacs = gflops / 2",
        "device": str(device),
        "tokenizer": cfg.tokenizer,
        # pretrained folders the model reads and a checkpoint of it does not contain
        "bases": {role: dict(entry) for role, entry in sorted((cfg.bases or {}).items())},
    }


def preset_report(variant: str, preset: str, **overrides: Any) -> dict[str, Any]:
    """Report for a preset without a checkpoint; `paper` on the meta device, `tiny` on the CPU."""
    cfg = preset_config(variant, preset, **overrides)
    if preset == "paper":
        return model_report(meta_model(cfg), "meta")
    return model_report(SlotVLA(cfg), "cpu")
