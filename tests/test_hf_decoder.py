"""The optional decoder backed by a transformers causal LM with peft LoRA, from a tiny local config."""

from __future__ import annotations

import numpy as np
import torch

from slotvla.checkpoint import load_checkpoint, save_checkpoint
from slotvla.model.config import DecoderConfig, preset_config
from slotvla.model.slotvla import SlotVLA
from slotvla.policy import SlotVLAPolicy

TINY_LLAMA = {
    "model_type": "llama",
    "hidden_size": 64,
    "intermediate_size": 128,
    "num_hidden_layers": 2,
    "num_attention_heads": 4,
    "num_key_value_heads": 4,
    "vocab_size": 128,
    "max_position_embeddings": 256,
}


def hf_config(**decoder):
    return preset_config(
        "orc", "tiny", decoder=DecoderConfig(backend="hf", d_model=64, hf_config=TINY_LLAMA, **decoder)
    )


def test_lora_decoder_serves_batched_like_alone():
    torch.manual_seed(0)
    policy = SlotVLAPolicy.from_model(SlotVLA(hf_config(lora_rank=4)))
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (2, 1, 128, 128, 3), dtype=np.uint8)
    proprio = rng.normal(size=(2, 8)).astype(np.float32)
    a = policy.new_episode("pick up the alphabet soup and place it in the basket", 0)
    b = policy.new_episode("put the bowl on the plate", 1)
    together = policy.step([a, b], images, proprio)
    alone = policy.step([b], images[1:], proprio[1:])
    np.testing.assert_allclose(together.actions[1], alone.actions[0], atol=1e-5)
    lora = [n for n, _ in policy.model.named_parameters() if "lora_" in n]
    assert lora, "peft injected LoRA adapters"


def test_local_folder_lm_loads_and_round_trips(tmp_path):
    from transformers import AutoConfig, AutoModelForCausalLM

    raw = dict(TINY_LLAMA)
    lm = AutoModelForCausalLM.from_config(AutoConfig.for_model(raw.pop("model_type"), **raw))
    lm.save_pretrained(tmp_path / "lm")  # safetensors by default
    cfg = preset_config(
        "oc", "tiny", decoder=DecoderConfig(backend="hf", d_model=64, hf_path=str(tmp_path / "lm"), lora_rank=0)
    )
    torch.manual_seed(0)
    model = SlotVLA(cfg)
    torch.testing.assert_close(
        model.decoder.backbone.body.layers[0].mlp.up_proj.weight, lm.model.layers[0].mlp.up_proj.weight
    )
    save_checkpoint(model, tmp_path / "ckpt")
    again = load_checkpoint(tmp_path / "ckpt")
    for (n1, p1), (_, p2) in zip(model.state_dict().items(), again.state_dict().items(), strict=True):
        torch.testing.assert_close(p1, p2, msg=n1)
