"""The whole SlotVLA model configuration, with the two presets and validation that explains itself."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal

Variant = Literal["orc", "oc", "dense"]
VARIANTS: tuple[str, ...] = ("orc", "oc", "dense")
PRESETS: tuple[str, ...] = ("tiny", "paper")
TOKENIZERS: tuple[str, ...] = ("hashed", "llm")


@dataclass(frozen=True)
class DecoderConfig:
    """The causal action decoder: the project's own transformer, or a Hugging Face causal LM + LoRA."""

    backend: Literal["native", "hf"] = "native"
    d_model: int = 128
    n_layers: int = 4
    n_heads: int = 4
    d_ff: int = 512
    dropout: float = 0.0
    # backend "hf": a local folder with a transformers causal LM (config.json + weights), or, when
    # `hf_config` is given instead, a model built from that config dict (used for meta-device FLOPs).
    hf_path: str | None = None
    hf_config: dict[str, Any] | None = None
    lora_rank: int = 16
    lora_alpha: int = 32
    lora_targets: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj")


@dataclass(frozen=True)
class EncoderConfig:
    """The visual encoder giving dense tokens V_t of shape (B, N, d_model) on a grid x grid lattice."""

    kind: Literal["conv", "prismatic"] = "conv"
    grid: int = 16  # tokens per side: N = grid * grid per camera
    conv_channels: tuple[int, ...] = (32, 64, 128)
    # kind "prismatic": OpenVLA's fused DINOv2 + SigLIP towers, built from transformers configs.
    dino_config: dict[str, Any] | None = None
    siglip_config: dict[str, Any] | None = None


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild a SlotVLA network; stored whole in a checkpoint's config.json."""

    variant: Variant = "orc"
    preset: str = "tiny"
    cameras: tuple[str, ...] = ("agentview",)
    image_size: int = 128
    d_model: int = 128  # width of the encoder output, slots, filter and relation tokens
    n_heads: int = 4
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    # slot attention (paper: 16 slots for L-Goal, 24 for the other suites; T refinement steps)
    num_slots: int = 24
    slot_iters: int = 3
    slot_mlp_hidden: int = 256
    carryover: bool = True  # paper eq. "slot carryover"; False is the temporal-consistency ablation
    # task-aware slot filter: Top-k with k = kept_slots; False passes every slot (the filter ablation)
    use_filter: bool = True
    kept_slots: int = 4
    # relation encoder: N_R learnable queries (paper: 16 for L-Goal, 24 otherwise)
    num_relation_queries: int = 24
    # instruction tokens: "hashed" words (an offline vocabulary of vocab_size ids, see tokenizer.py) or
    # "llm": the decoder LM's own tokenizer and (frozen) embedding table, from the "llm" base folder
    tokenizer: Literal["hashed", "llm"] = "hashed"
    vocab_size: int = 4096
    max_language_tokens: int = 48
    # language tokens assumed by FLOP accounting when no instruction is given (see accounting.py)
    accounting_language_tokens: int = 12
    proprio_dim: int = 8
    action_dim: int = 7
    action_bins: int = 256
    # q01 / q99 of each action dimension in the training data; the last (gripper) is not normalised.
    action_q01: tuple[float, ...] = (-1.0,) * 7
    action_q99: tuple[float, ...] = (1.0,) * 7
    # mean / std of each proprio dimension in the training data (stage 2 sets them); the decoder reads
    # (o_t - mean) / std. None: o_t as is (checkpoints trained before normalisation).
    proprio_mean: tuple[float, ...] | None = None
    proprio_std: tuple[float, ...] | None = None
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    # pretrained parts read from local folders, by role ("vision" or "dino" + "siglip", "llm"):
    # {"path": folder, "digest": "sha256:..."}; checkpoints hold none of their weights (see bases.py)
    bases: dict[str, dict[str, str]] | None = None

    def __post_init__(self) -> None:
        problems = []
        if self.tokenizer not in TOKENIZERS:
            problems.append(f"tokenizer is {self.tokenizer!r}, expected one of {', '.join(TOKENIZERS)}")
        if self.bases is not None:
            from slotvla.model.bases import check_roles  # bases.py needs torch; a config without bases does not

            problems += check_roles(self.bases)
            if ({"vision", "dino", "siglip"} & set(self.bases)) and self.encoder.kind != "prismatic":
                problems.append("bases name vision towers, so encoder.kind must be 'prismatic'")
            if "llm" in self.bases and self.decoder.backend != "hf":
                problems.append("bases name an 'llm' folder, so decoder.backend must be 'hf'")
            if "llm" in self.bases and self.decoder.lora_rank < 1:
                problems.append("the 'llm' base is frozen and learns through LoRA: decoder.lora_rank must be >= 1")
        if self.tokenizer == "llm" and not (self.bases and "llm" in self.bases):
            problems.append("tokenizer 'llm' reads the LM's tokenizer folder: bases needs an 'llm' entry")
        if self.variant not in VARIANTS:
            problems.append(f"variant is {self.variant!r}, expected one of {', '.join(VARIANTS)}")
        if not self.cameras:
            problems.append("cameras is empty, expected at least one camera name")
        if self.d_model % self.n_heads:
            problems.append(f"d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if self.use_filter and not 1 <= self.kept_slots <= self.num_slots:
            problems.append(f"kept_slots is {self.kept_slots}, expected 1..num_slots ({self.num_slots})")
        if self.slot_iters < 1:
            problems.append(f"slot_iters is {self.slot_iters}, expected >= 1")
        if len(self.action_q01) != self.action_dim or len(self.action_q99) != self.action_dim:
            problems.append(f"action_q01/action_q99 need {self.action_dim} values each")
        elif any(hi <= lo for lo, hi in zip(self.action_q01[:-1], self.action_q99[:-1], strict=True)):
            problems.append("action_q99 must be greater than action_q01 in every normalised dimension")
        if (self.proprio_mean is None) != (self.proprio_std is None):
            problems.append("proprio_mean and proprio_std are set together or not at all")
        elif self.proprio_mean is not None:
            if len(self.proprio_mean) != self.proprio_dim or len(self.proprio_std) != self.proprio_dim:
                problems.append(f"proprio_mean/proprio_std need {self.proprio_dim} values each")
            elif min(self.proprio_std) <= 0:
                problems.append("proprio_std must be > 0 in every dimension")
        if self.encoder.kind == "conv" and self.image_size % (2 * self.encoder.grid):
            problems.append(f"image_size {self.image_size} is not a multiple of 2 * grid ({2 * self.encoder.grid})")
        if problems:
            raise ValueError("invalid SlotVLA config: " + "; ".join(problems))

    # --- token counts, as the paper's tables count them -------------------------------------------
    @property
    def dense_tokens(self) -> int:
        """N: dense visual tokens per step over all cameras."""
        return self.encoder.grid**2 * len(self.cameras)

    @property
    def object_tokens(self) -> int:
        """N_S: slots passed to the decoder (all slots when the filter is off); 0 for dense."""
        if self.variant == "dense":
            return 0
        return self.kept_slots if self.use_filter else self.num_slots

    @property
    def relation_tokens(self) -> int:
        """N_R: relation tokens; only the orc variant has them."""
        return self.num_relation_queries if self.variant == "orc" else 0

    @property
    def visual_tokens_per_step(self) -> int:
        """Visual tokens the decoder reads per step: N_S + N_R (orc), N_S (oc), N (dense)."""
        if self.variant == "dense":
            return self.dense_tokens
        return self.object_tokens + self.relation_tokens

    # --- serialisation ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> ModelConfig:
        """Rebuild a config, rejecting unknown keys by name rather than ignoring them."""
        raw = dict(raw)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"config.json has unknown keys {unknown}; expected a subset of {sorted(known)}")
        sub = {"encoder": EncoderConfig, "decoder": DecoderConfig}
        for key, kind in sub.items():
            if key in raw:
                fields = {f.name for f in dataclasses.fields(kind)}
                bad = sorted(set(raw[key]) - fields)
                if bad:
                    raise ValueError(f"config.json {key} has unknown keys {bad}")
                raw[key] = kind(**_tuples(raw[key]))
        return cls(**_tuples(raw))

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)


def _tuples(d: dict[str, Any]) -> dict[str, Any]:
    """JSON has no tuples: turn lists back into tuples so configs compare and hash."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


# Llama-2-7B, OpenVLA's language backbone (transformers LlamaConfig keys).
LLAMA2_7B: dict[str, Any] = {
    "model_type": "llama",
    "hidden_size": 4096,
    "intermediate_size": 11008,
    "num_hidden_layers": 32,
    "num_attention_heads": 32,
    "num_key_value_heads": 32,
    "vocab_size": 32064,  # OpenVLA pads Llama-2's 32000 to a multiple of 64
    "max_position_embeddings": 4096,
    "rms_norm_eps": 1e-5,
}
# OpenVLA's fused vision towers at 224 px with patch 14: 16 x 16 = 256 patches each.
DINOV2_LARGE: dict[str, Any] = {
    "hidden_size": 1024,
    "num_hidden_layers": 24,
    "num_attention_heads": 16,
    "mlp_ratio": 4,
    "patch_size": 14,
    "image_size": 224,
}
SIGLIP_SO400M: dict[str, Any] = {
    "hidden_size": 1152,
    "intermediate_size": 4304,
    "num_hidden_layers": 27,
    "num_attention_heads": 16,
    "patch_size": 14,
    "image_size": 224,
}


def preset_config(variant: str, preset: str = "tiny", **overrides: Any) -> ModelConfig:
    """The named preset for a variant; `overrides` change single fields (ablation flags)."""
    if preset == "tiny":
        base = ModelConfig(variant=variant, preset="tiny")  # type: ignore[arg-type]
    elif preset == "paper":
        base = ModelConfig(
            variant=variant,  # type: ignore[arg-type]
            preset="paper",
            image_size=224,
            d_model=1024,
            n_heads=16,
            encoder=EncoderConfig(kind="prismatic", grid=16, dino_config=DINOV2_LARGE, siglip_config=SIGLIP_SO400M),
            num_slots=24,
            slot_mlp_hidden=2048,
            num_relation_queries=24,
            # OpenVLA's prompt "In: What action should the robot take to {instruction}?\nOut:" is about
            # 9 words of template plus ~10 of a LIBERO instruction, ~1.3 Llama-2 tokens a word.
            accounting_language_tokens=25,
            max_language_tokens=64,
            decoder=DecoderConfig(backend="hf", d_model=4096, hf_config=LLAMA2_7B),
        )
    else:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    return base.replace(**overrides) if overrides else base


def with_bases(
    cfg: ModelConfig,
    *,
    vision: str | None = None,
    dino: str | None = None,
    siglip: str | None = None,
    llm: str | None = None,
) -> ModelConfig:
    """cfg on pretrained local folders, each pinned now by its content digest: the towers' shapes,
    image size and grid from the vision folder(s), the decoder width and tokenizer from the LM's."""
    from slotvla.model.bases import BaseModelError, pin, read_config, tower_configs

    bases = pin({"vision": vision, "dino": dino, "siglip": siglip, "llm": llm})
    if not bases:
        return cfg
    changes: dict[str, Any] = {"bases": bases}
    if {"vision", "dino", "siglip"} & set(bases):
        if not ("vision" in bases or {"dino", "siglip"} <= set(bases)):
            raise BaseModelError("give a fused --vision folder, or both --dino and --siglip")
        d, s = tower_configs(bases)
        # SigLIP has fixed position embeddings for its own size; DINOv2 interpolates to any size
        size, patch = s.get("image_size"), s.get("patch_size")
        if not size or not patch or size % patch or d.get("patch_size") != patch:
            raise BaseModelError(
                f"vision towers: SigLIP is {size} px with patch {patch}, DINOv2 has patch {d.get('patch_size')}; "
                "expected one patch size that divides SigLIP's image_size (OpenVLA: 224 px, patch 14)"
            )
        changes["image_size"] = size
        changes["encoder"] = EncoderConfig(kind="prismatic", grid=size // patch, dino_config=d, siglip_config=s)
    if "llm" in bases:
        hidden = read_config(bases["llm"]["path"]).get("hidden_size")
        if not isinstance(hidden, int):
            raise BaseModelError(f"base folder {bases['llm']['path']}: config.json has no integer hidden_size")
        changes["decoder"] = dataclasses.replace(
            cfg.decoder, backend="hf", d_model=hidden, hf_path=None, hf_config=None
        )
        changes["tokenizer"] = "llm"
    return cfg.replace(**changes)
