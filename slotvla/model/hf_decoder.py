"""A decoder backbone backed by a Hugging Face causal LM with LoRA adapters (the paper's AD_LoRA).

Loaded from a local folder only (`local_files_only=True`): this project never fetches weights. The
folder is the "llm" base of the config (a frozen base: its weights stay out of checkpoints, only the
LoRA adapters are trained and saved), or the older `hf_path` (whose weights a checkpoint copies). The
LM reads input embeddings; its vocabulary head is not used, the action head of `ActionDecoder` is.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from slotvla.model.config import DecoderConfig


class HFDecoder(nn.Module):
    """Same call signature as `NativeDecoder`: (embeds, valid, positions, cache) -> (hidden, cache)."""

    def __init__(self, cfg: DecoderConfig, base_path: str | None = None, base_dtype: torch.dtype | None = None):
        """base_path: the "llm" base folder (wins over cfg.hf_path); base_dtype: the LM's weights' dtype."""
        super().__init__()
        from transformers import AutoConfig, AutoModelForCausalLM

        folder = base_path or cfg.hf_path
        if folder:
            kw = {"dtype": base_dtype} if base_dtype is not None else {}
            lm = AutoModelForCausalLM.from_pretrained(folder, local_files_only=True, **kw)
        elif cfg.hf_config:
            raw = dict(cfg.hf_config)
            lm = AutoModelForCausalLM.from_config(AutoConfig.for_model(raw.pop("model_type"), **raw))
            if base_dtype is not None:
                lm = lm.to(base_dtype)
        else:
            raise ValueError("decoder backend 'hf' needs an 'llm' base folder, hf_path (a local folder) or hf_config")
        if lm.config.hidden_size != cfg.d_model:
            raise ValueError(f"decoder d_model is {cfg.d_model} but the LM's hidden_size is {lm.config.hidden_size}")
        if cfg.lora_rank > 0:
            from peft import LoraConfig, get_peft_model

            lora = LoraConfig(r=cfg.lora_rank, lora_alpha=cfg.lora_alpha, target_modules=list(cfg.lora_targets))
            lm = get_peft_model(lm, lora)
        self.lm = lm
        self.lora = cfg.lora_rank > 0

    def token_embeddings(self) -> nn.Embedding:
        """The LM's own input embedding table (the instruction's embeddings in the paper preset)."""
        return self.lm.get_input_embeddings()

    @property
    def body(self) -> nn.Module:
        """The transformer body without the vocabulary head (saves a 32k-way projection per token).

        A property, not a submodule, so that its weights are saved once, under `lm`.
        """
        return self.lm.get_base_model().get_decoder() if self.lora else self.lm.get_decoder()

    def forward(self, embeds: torch.Tensor, valid: torch.Tensor, positions: torch.Tensor, cache: Any):
        """embeds (B, L, D), valid (B, L_past + L) bool, positions (B, L) -> hidden (B, L, D), cache."""
        # On the meta device (FLOP counting) transformers cannot inspect mask values; every token of the
        # accounting step is valid, so no mask is the same mask.
        mask = None if valid.is_meta else valid.long()
        out = self.body(
            inputs_embeds=embeds,
            attention_mask=mask,
            position_ids=positions,
            past_key_values=cache,
            use_cache=True,
        )
        return out.last_hidden_state, out.past_key_values
