"""The SlotVLA network, assembled in the order data flows through it (paper sec. 3).

    images -> VisualEncoder -> V_t (B, N, d)
    V_t, slots_{t-1} -> SlotAttention (GRU, T iters, carryover) -> S~_t (B, K, d) -> SlotHeads (stage 1)
    S~_t, P -> TaskAwareSlotFilter -> relevance (B, K), Top-k -> S_t (B, N_S, d)
    V_t, S_t -> RelationEncoder -> R_t (B, N_R, d)                                       (orc only)
    [S_t; R_t; P; o_t] -> ActionDecoder -> 7 action tokens of 256 bins

Variant `oc` drops R_t; variant `dense` feeds all of V_t and has no slots (the OpenVLA-style baseline).

Pretrained bases (DINOv2 + SigLIP towers, the Llama decoder; `cfg.bases`) are frozen: no stage trains
them (the LM learns through its LoRA adapters) and checkpoints leave their weights out.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from slotvla.model.action_decoder import ActionDecoder, NativeDecoder
from slotvla.model.bases import verify as verify_bases
from slotvla.model.config import ModelConfig
from slotvla.model.encoder import VisualEncoder
from slotvla.model.relation_encoder import RelationEncoder
from slotvla.model.slot_attention import SlotAttention
from slotvla.model.slot_filter import TaskAwareSlotFilter, gather_slots
from slotvla.model.slot_heads import SlotHeads, SlotPredictions
from slotvla.model.tokenizer import InstructionTokenizer, LMTokenizer, build_tokenizer

# token types, added to the decoder inputs so that it can tell the segments apart
_OBJECT, _RELATION, _DENSE, _LANGUAGE, _PROPRIO = range(5)


@dataclass
class Perception:
    """Everything the encoder side computes for one frame of B episodes."""

    dense: torch.Tensor  # V_t (B, N, d)
    visual_tokens: torch.Tensor  # what the decoder reads: [S_t; R_t], S_t or V_t, (B, n_visual, d)
    visual_types: torch.Tensor  # (n_visual,) token type of each visual token
    slots: torch.Tensor | None = None  # S~_t^(T), final slots (B, K, d): carried to the next step
    attention: torch.Tensor | None = None  # last slot-attention iteration (B, K, N)
    heads: SlotPredictions | None = None  # boxes, objectness, masks
    relevance_logits: torch.Tensor | None = None  # (B, K)
    kept: torch.Tensor | None = None  # (B, N_S) indices of kept slots, ascending


class SlotVLA(nn.Module):
    """The whole policy network; `SlotVLAPolicy` (slotvla.policy) wraps it for serving."""

    def __init__(self, cfg: ModelConfig, base_dtype: torch.dtype | None = None):
        """base_dtype: dtype of the pretrained towers and LM (bfloat16 on a GPU); trained parts stay float32."""
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        bases = cfg.bases or {}
        if bases:
            verify_bases(bases)  # the folders are the ones pinned in the config, before anything is read from them
        self.encoder = VisualEncoder(cfg, base_dtype)
        if cfg.tokenizer == "llm":
            # P from the LM's own embedding table (frozen, read from the decoder, not copied) projected to d
            self.language: nn.Module = nn.Linear(cfg.decoder.d_model, d)
        else:
            self.language = nn.Embedding(cfg.vocab_size, d)
        self.language_pos = nn.Embedding(cfg.max_language_tokens, d)
        if cfg.variant != "dense":
            self.slot_attention = SlotAttention(cfg.num_slots, d, cfg.slot_iters, cfg.slot_mlp_hidden)
            self.slot_heads = SlotHeads(d, cfg.encoder.grid)
            self.slot_filter = TaskAwareSlotFilter(d, cfg.n_heads, cfg.kept_slots, enabled=cfg.use_filter)
        if cfg.variant == "orc":
            self.relation_encoder = RelationEncoder(d, cfg.n_heads, cfg.num_relation_queries)
        dd = cfg.decoder.d_model
        self.visual_proj = nn.Linear(d, dd)
        self.language_proj = nn.Linear(d, dd)
        self.proprio_proj = nn.Sequential(nn.Linear(cfg.proprio_dim, dd), nn.GELU(), nn.Linear(dd, dd))
        self.type_embed = nn.Embedding(5, dd)
        max_positions = cfg.visual_tokens_per_step + cfg.max_language_tokens + 1 + cfg.action_dim
        if cfg.decoder.backend == "native":
            backbone: nn.Module = NativeDecoder(cfg.decoder, max_positions)
        else:
            from slotvla.model.hf_decoder import HFDecoder

            llm = bases.get("llm")
            backbone = HFDecoder(cfg.decoder, llm["path"] if llm else None, base_dtype)
        self.decoder = ActionDecoder(backbone, dd, cfg.action_dim, cfg.action_bins)
        for p in self.base_parameters():
            p.requires_grad_(False)
        self._tokenizer: InstructionTokenizer | LMTokenizer | None = None

    @property
    def tokenizer(self) -> InstructionTokenizer | LMTokenizer:
        """The config's instruction tokenizer, built on first use (the LM's is read from its folder)."""
        if self._tokenizer is None:
            self._tokenizer = build_tokenizer(self.cfg)
        return self._tokenizer

    # --- pretrained bases ----------------------------------------------------------------------------
    def base_modules(self) -> list[nn.Module]:
        """The pretrained parts no stage trains: the vision towers, and the LM when it has LoRA adapters."""
        mods: list[nn.Module] = []
        if self.cfg.encoder.kind == "prismatic":
            mods += self.encoder.backbone.towers()
        if self.cfg.decoder.backend == "hf" and self.cfg.decoder.lora_rank > 0:
            mods.append(self.decoder.backbone.lm)
        return mods

    def base_parameters(self) -> list[nn.Parameter]:
        """Parameters of `base_modules`, the LoRA adapters excepted."""
        return [p for m in self.base_modules() for n, p in m.named_parameters() if "lora_" not in n]

    def base_state_keys(self) -> set[str]:
        """state_dict keys read from base folders, which a checkpoint does not copy (empty without bases)."""
        bases = self.cfg.bases or {}
        prefixes: list[str] = []
        if {"vision", "dino", "siglip"} & set(bases):
            prefixes += ["encoder.backbone.dino.", "encoder.backbone.siglip."]
        if "llm" in bases:
            prefixes.append("decoder.backbone.lm.")
        if not prefixes:
            return set()
        return {k for k in self.state_dict() if k.startswith(tuple(prefixes)) and "lora_" not in k}

    def train(self, mode: bool = True) -> SlotVLA:
        """As nn.Module.train, but the frozen towers stay in eval mode (no dropout in what never learns)."""
        super().train(mode)
        if self.cfg.encoder.kind == "prismatic":
            for m in self.encoder.backbone.towers():
                m.eval()
        return self

    # --- stage 1 side ------------------------------------------------------------------------------
    def encode_language(self, ids: torch.Tensor) -> torch.Tensor:
        """Instruction token ids (B, M) -> P (B, M, d); computed once per episode."""
        if self.cfg.tokenizer == "llm":
            table = self.decoder.backbone.token_embeddings()
            tokens = table(ids)  # (B, M, D_lm), the LM's frozen embeddings
            return self.language(tokens.to(self.language.weight.dtype)) + self.language_pos.weight[: ids.shape[1]]
        return self.language(ids) + self.language_pos.weight[: ids.shape[1]]

    def initial_slots(self, noise: torch.Tensor) -> torch.Tensor:
        """The t = 0 slots from noise (B, K, d) ~ N(0, 1)."""
        return self.slot_attention.initial_slots(noise)

    def perceive(
        self,
        images: torch.Tensor,
        start_slots: torch.Tensor | None,
        language: torch.Tensor,
        language_valid: torch.Tensor,
    ) -> Perception:
        """images (B, n_cam, 3, H, W) in [0, 1]; start_slots (B, K, d) (previous final slots, or the
        t = 0 initialisation); language P (B, M, d) with valid (B, M) -> Perception."""
        dense = self.encoder(images)  # (B, N, d)
        if self.cfg.variant == "dense":
            types = torch.full((dense.shape[1],), _DENSE, device=dense.device)
            return Perception(dense=dense, visual_tokens=dense, visual_types=types)
        if start_slots is None:
            raise ValueError("slot variants need start_slots (B, K, d): carried slots or initial_slots(noise)")
        slots, attention = self.slot_attention(dense, start_slots)  # (B, K, d), (B, K, N)
        first_camera = dense[:, : self.cfg.encoder.grid**2]
        heads = self.slot_heads(slots, first_camera)
        relevance = self.slot_filter.relevance(slots, language, language_valid)  # (B, K)
        kept = self.slot_filter.select(relevance)  # (B, N_S)
        objects = gather_slots(slots, kept)  # S_t (B, N_S, d)
        tokens, types = [objects], [torch.full((objects.shape[1],), _OBJECT)]
        if self.cfg.variant == "orc":
            relations = self.relation_encoder(dense, objects)  # R_t (B, N_R, d)
            tokens.append(relations)
            types.append(torch.full((relations.shape[1],), _RELATION))
        return Perception(
            dense=dense,
            visual_tokens=torch.cat(tokens, dim=1),
            visual_types=torch.cat(types).to(dense.device),
            slots=slots,
            attention=attention,
            heads=heads,
            relevance_logits=relevance,
            kept=kept,
        )

    # --- stage 2 side ------------------------------------------------------------------------------
    def decoder_prefix(
        self, perception: Perception, language: torch.Tensor, language_valid: torch.Tensor, proprio: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """[visual; P; o_t] as decoder embeddings (B, L, D) and their validity (B, L) bool."""
        b = proprio.shape[0]
        proprio = self.normalize_proprio(proprio)
        visual = self.visual_proj(perception.visual_tokens) + self.type_embed(perception.visual_types)
        lang = self.language_proj(language) + self.type_embed.weight[_LANGUAGE]
        prop = self.proprio_proj(proprio).unsqueeze(1) + self.type_embed.weight[_PROPRIO]  # (B, 1, D)
        embeds = torch.cat([visual, lang, prop], dim=1)
        ones = language_valid.new_ones
        valid = torch.cat([ones(b, visual.shape[1]), language_valid, ones(b, 1)], dim=1)
        return embeds, valid

    def normalize_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        """o_t (B, P) in env units -> (o_t - mean) / std with the training data's statistics.

        Raw, the gripper fingers' opening (0.039 m open, 0.028 m holding a can) is a hundredth of the
        eef axis-angle's scale, so the decoder barely sees whether it holds the object.
        """
        if self.cfg.proprio_mean is None:
            return proprio
        mean = torch.tensor(self.cfg.proprio_mean, dtype=proprio.dtype, device=proprio.device)
        std = torch.tensor(self.cfg.proprio_std, dtype=proprio.dtype, device=proprio.device)
        return (proprio - mean) / std

    def action_logits(self, prefix: torch.Tensor, valid: torch.Tensor, target_bins: torch.Tensor) -> torch.Tensor:
        """Teacher-forced logits (B, 7, bins) for the cross-entropy of stage 2."""
        return self.decoder(prefix, valid, target_bins)

    def generate(self, prefix: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Greedy action bins (B, 7) and their logits (B, 7, bins)."""
        return self.decoder.generate(prefix, valid)

    # --- parameter groups for the two training stages ----------------------------------------------
    def stage1_modules(self) -> list[nn.Module]:
        """Encoder, language embedding, slot attention, heads and filter: trained in stage 1, then frozen."""
        mods: list[nn.Module] = [self.encoder, self.language, self.language_pos]
        if self.cfg.variant != "dense":
            mods += [self.slot_attention, self.slot_heads, self.slot_filter]
        return mods
