"""Checkpoints: a directory with config.json, model.safetensors and README.md (the model card).

Never pickle: weights are safetensors, the config is JSON. Loading checks the config against the
weights tensor by tensor and names the first problems it finds.

A model on pretrained bases (config.json "bases": DINOv2 + SigLIP, Llama) saves only what it trained:
slot modules, relation encoder, projections, action head and LoRA adapters. The bases are named in
config.json by folder and content digest, and loading refuses a folder that is missing or differs.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from slotvla.model.bases import BaseModelError
from slotvla.model.config import ModelConfig
from slotvla.model.slotvla import SlotVLA
from slotvla.run_record import write_whole
from slotvla.train.card import base_lines

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
CARD_FILE = "README.md"


class CheckpointError(ValueError):
    """A checkpoint directory that cannot be loaded; the message says what is wrong."""


def file_digest(path: Path) -> str:
    """'sha256:<hex>' of a file, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return "sha256:" + h.hexdigest()


def default_card(cfg: ModelConfig) -> str:
    return (
        f"# SlotVLA {cfg.variant} ({cfg.preset} preset)\n\n"
        "Freshly initialised weights: not trained. Written by `slotvla init`.\n\n"
        f"- visual tokens per step: {cfg.visual_tokens_per_step}\n"
        f"- cameras: {', '.join(cfg.cameras)} at {cfg.image_size}x{cfg.image_size} RGB\n"
        + "".join(line + "\n" for line in base_lines(cfg.bases))
    )


def save_checkpoint(model: SlotVLA, out_dir: str | Path, card: str | None = None) -> Path:
    """Write config.json, model.safetensors and README.md into out_dir (created if needed).

    The weights of the config's bases are left out: config.json names their folders and digests."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = model.base_state_keys()
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items() if k not in base}
    tmp = out / (WEIGHTS_FILE + ".tmp")
    save_file(state, str(tmp), metadata={"format": "pt", "variant": model.cfg.variant})
    tmp.replace(out / WEIGHTS_FILE)  # atomic: a crash never leaves a half-written weights file
    # whole or not at all, as the weights: a job stopped mid-save (`timeout`) must not leave half a file
    write_whole(out / CONFIG_FILE, model.cfg.to_json() + "\n")
    if card is not None or not (out / CARD_FILE).exists():
        write_whole(out / CARD_FILE, card if card is not None else default_card(model.cfg))
    return out


def load_config(ckpt_dir: str | Path) -> ModelConfig:
    path = Path(ckpt_dir) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"checkpoint {ckpt_dir}: missing {CONFIG_FILE}")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {ckpt_dir}: {CONFIG_FILE} is not valid JSON ({e})") from None
    try:
        return ModelConfig.from_dict(raw)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {ckpt_dir}: {e}") from None


def load_checkpoint(
    ckpt_dir: str | Path, device: str | torch.device = "cpu", base_dtype: torch.dtype | None = None
) -> SlotVLA:
    """Rebuild the model from config.json (reading its bases from their folders, in `base_dtype`) and
    fill it from model.safetensors, checking every tensor."""
    ckpt = Path(ckpt_dir)
    if not ckpt.is_dir():
        raise CheckpointError(f"checkpoint {ckpt} is not a directory")
    cfg = load_config(ckpt)
    weights = ckpt / WEIGHTS_FILE
    if not weights.is_file():
        raise CheckpointError(f"checkpoint {ckpt}: missing {WEIGHTS_FILE}")
    try:
        state = load_file(str(weights), device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        size = weights.stat().st_size
        raise CheckpointError(
            f"checkpoint {ckpt}: {WEIGHTS_FILE} ({size} bytes) is truncated or corrupt: {e}"
        ) from None
    try:
        model = SlotVLA(cfg, base_dtype)
    except BaseModelError as e:
        raise CheckpointError(f"checkpoint {ckpt}: {e}") from None
    base = model.base_state_keys()
    expected = {k: v for k, v in model.state_dict().items() if k not in base}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [
        f"{k}: file {tuple(state[k].shape)} vs config {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state and state[k].shape != v.shape
    ]
    if missing or unexpected or wrong:
        parts = []
        if wrong:
            parts.append(f"{len(wrong)} tensors differ in shape from config.json (first: {'; '.join(wrong[:3])})")
        if missing:
            parts.append(f"{len(missing)} tensors missing from {WEIGHTS_FILE} (first: {', '.join(missing[:3])})")
        if unexpected:
            parts.append(f"{len(unexpected)} tensors not in the config's model (first: {', '.join(unexpected[:3])})")
        raise CheckpointError(f"checkpoint {ckpt}: config.json does not match {WEIGHTS_FILE}: " + "; ".join(parts))
    missing, unexpected = model.load_state_dict(state, strict=False)
    assert not unexpected and set(missing) <= base, (missing, unexpected)  # checked above, key by key
    return model.to(device).eval()
