"""The policy-level API the server calls: per-episode state in, actions and new state out.

A server keeps one `EpisodeState` per live episode and hands a batch of them, possibly at different
steps, to `SlotVLAPolicy.step`. States are immutable: `step` returns new ones, so an answer that is
lost on the wire can be recomputed or replayed without having advanced anything.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from slotvla.accounting import measure_step_flops
from slotvla.actions import ActionCodec
from slotvla.libero.proprio import PROPRIO_DIM, PROPRIO_MEANING, PROPRIO_RANGE
from slotvla.libero.protocol import ACTION_MEANING
from slotvla.model.config import ModelConfig
from slotvla.model.slotvla import Perception, SlotVLA
from slotvla.model.step import run_step


@dataclass(frozen=True)
class PolicySpec:
    """What a client must know to call the policy; the server's ModelInfo carries all of it."""

    variant: str
    preset: str
    cameras: tuple[str, ...]
    image_size: int
    proprio_dim: int
    proprio_meaning: str
    action_dim: int
    action_meaning: str
    object_tokens: int
    relation_tokens: int
    dense_tokens: int
    language_tokens_max: int
    visual_tokens_per_step: int
    gmacs_per_step: float
    gflops_per_step: float
    params: int
    checkpoint_digest: str
    # pretrained bases the checkpoint was trained on: (role, folder, content digest); () for none
    bases: tuple[tuple[str, str, str], ...] = ()
    compute_dtype: str = "float32"  # "bfloat16" where the towers and the LM run in bf16 (GPU)
    # (low, high) of each proprio entry in its units; a value outside is refused (empty: no check)
    proprio_range: tuple[tuple[float, float], ...] = ()
    # K slots per frame, whether the filter picks N_S of them, whether slots carry over between steps
    # (what the paper's ablations change); 0 / False / False for dense
    num_slots: int = 0
    slot_filter: bool = False
    slot_carryover: bool = False


@dataclass(frozen=True)
class EpisodeState:
    """Memory of one episode between steps (tensors on the policy's device, never modified)."""

    instruction: str
    seed: int
    step: int
    language: torch.Tensor  # P (M, d), encoded once at the episode's start
    noise: torch.Tensor | None  # (K, d) N(0, 1) draws for the slot initialisation, from `seed`
    slots: torch.Tensor | None  # (K, d) final slots of the previous step; None before step 0

    def nbytes(self) -> int:
        tensors = [t for t in (self.language, self.noise, self.slots) if t is not None]
        return sum(t.numel() * t.element_size() for t in tensors)


@dataclass(frozen=True)
class Explanation:
    """Why the policy acted: the slots it saw and which of them it kept."""

    boxes: np.ndarray  # (K, 4) float32 cx, cy, w, h in [0, 1] of the upright image
    objectness: np.ndarray  # (K,) float32 in [0, 1]
    relevance: np.ndarray  # (K,) float32 in [0, 1]
    kept: np.ndarray  # (N_S,) int64 indices of the slots passed to the decoder


@dataclass(frozen=True)
class BatchStepResult:
    """What `SlotVLAPolicy.step` gives for a batch of episodes: one row of each per episode."""

    actions: np.ndarray  # (B, action_dim) float32 in env units
    states: list[EpisodeState]
    explanations: list[Explanation] | None
    language_tokens: list[int]


def _flush_denormal_early(device: str | torch.device, flush: bool) -> None:
    """Set flush-to-zero on this thread before its first parallel region: torch's OpenMP workers copy
    the flag from it when they start, and never see a later `set_flush_denormal` (see `step`)."""
    if flush and torch.device(device).type == "cpu":
        torch.set_flush_denormal(True)


class SlotVLAPolicy:
    """A SlotVLA model ready to serve: input checks, per-episode state, batched greedy steps."""

    def __init__(
        self,
        model: SlotVLA,
        device: str | torch.device = "cpu",
        digest: str = "",
        flush_denormal: bool = True,
        compute_dtype: torch.dtype = torch.float32,
    ):
        """`flush_denormal`: on a CPU, compute denormal floats as zero during steps (see `step`).
        `compute_dtype` bfloat16: steps run under bf16 autocast (the towers and LM were loaded in bf16)."""
        _flush_denormal_early(device, flush_denormal)
        self.model = model.to(device).eval()
        self.flush_denormal = flush_denormal
        self.cfg: ModelConfig = model.cfg
        self.device = torch.device(device)
        self.compute_dtype = compute_dtype
        self.tokenizer = model.tokenizer
        self.codec = ActionCodec(self.cfg.action_q01, self.cfg.action_q99, self.cfg.action_bins)
        with self._autocast():
            flops = measure_step_flops(model, self.device)
        self.spec = PolicySpec(
            variant=self.cfg.variant,
            preset=self.cfg.preset,
            cameras=self.cfg.cameras,
            image_size=self.cfg.image_size,
            proprio_dim=self.cfg.proprio_dim,
            proprio_meaning=PROPRIO_MEANING,
            proprio_range=PROPRIO_RANGE if self.cfg.proprio_dim == PROPRIO_DIM else (),
            action_dim=self.cfg.action_dim,
            action_meaning=ACTION_MEANING,
            object_tokens=self.cfg.object_tokens,
            relation_tokens=self.cfg.relation_tokens,
            dense_tokens=self.cfg.dense_tokens,
            language_tokens_max=self.cfg.max_language_tokens,
            visual_tokens_per_step=self.cfg.visual_tokens_per_step,
            gmacs_per_step=flops / 2e9,
            gflops_per_step=flops / 1e9,
            params=sum(p.numel() for p in model.parameters()),
            checkpoint_digest=digest,
            bases=tuple((role, e["path"], e["digest"]) for role, e in sorted((self.cfg.bases or {}).items())),
            compute_dtype=str(compute_dtype).removeprefix("torch."),
            num_slots=0 if self.cfg.variant == "dense" else self.cfg.num_slots,
            slot_filter=self.cfg.variant != "dense" and self.cfg.use_filter,
            slot_carryover=self.cfg.variant != "dense" and self.cfg.carryover,
        )

    def _autocast(self):
        """bf16 autocast on the policy's device when it computes in bf16; else nothing."""
        if self.compute_dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.compute_dtype)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "cpu",
        flush_denormal: bool = True,
        compute_dtype: torch.dtype | None = None,
    ) -> SlotVLAPolicy:
        """Load a checkpoint onto `device`. compute_dtype (default: bfloat16 on CUDA, float32 elsewhere)
        is the dtype the pretrained towers and LM are loaded in and the steps autocast to."""
        from slotvla.checkpoint import WEIGHTS_FILE, file_digest, load_checkpoint

        _flush_denormal_early(device, flush_denormal)
        if compute_dtype is None:
            compute_dtype = torch.bfloat16 if torch.device(device).type == "cuda" else torch.float32
        base_dtype = None if compute_dtype == torch.float32 else compute_dtype
        model = load_checkpoint(path, device, base_dtype=base_dtype)
        digest = file_digest(Path(path) / WEIGHTS_FILE)
        return cls(model, device, digest=digest, flush_denormal=flush_denormal, compute_dtype=compute_dtype)

    @classmethod
    def from_model(cls, model: SlotVLA, device: str | torch.device = "cpu") -> SlotVLAPolicy:
        return cls(model, device)

    # --- episodes ----------------------------------------------------------------------------------
    @torch.inference_mode()
    def new_episode(self, instruction: str, seed: int) -> EpisodeState:
        """Tokenize and encode the instruction once; draw the slot initialisation noise from `seed`."""
        if not isinstance(instruction, str) or not instruction.strip():
            raise ValueError("instruction is empty; expected a task description such as 'put the bowl on the plate'")
        ids = torch.tensor([self.tokenizer.encode(instruction)], device=self.device)
        with self._autocast():
            language = self.model.encode_language(ids)[0].float().clone()  # (M, d)
        noise = None
        if self.cfg.variant != "dense":
            gen = torch.Generator().manual_seed(int(seed) & 0xFFFF_FFFF_FFFF_FFFF)
            noise = torch.randn(self.cfg.num_slots, self.cfg.d_model, generator=gen).to(self.device)
        return EpisodeState(instruction=instruction, seed=int(seed), step=0, language=language, noise=noise, slots=None)

    def check_inputs(self, images: np.ndarray, proprio: np.ndarray, batch: int) -> None:
        """Raise ValueError naming the field when images or proprio do not match the spec."""
        n_cam, size = len(self.cfg.cameras), self.cfg.image_size
        want = (batch, n_cam, size, size, 3)
        if not isinstance(images, np.ndarray) or images.dtype != np.uint8:
            raise ValueError(
                f"images must be a uint8 array of shape {want}, got {getattr(images, 'dtype', type(images))}"
            )
        if images.shape != want:
            raise ValueError(
                f"images have shape {images.shape}, expected {want} "
                f"(batch, cameras {list(self.cfg.cameras)}, {size}x{size} RGB)"
            )
        pwant = (batch, self.cfg.proprio_dim)
        if not isinstance(proprio, np.ndarray) or proprio.shape != pwant:
            raise ValueError(f"proprio has shape {getattr(proprio, 'shape', None)}, expected {pwant}")
        if not np.isfinite(proprio).all():
            raise ValueError("proprio contains NaN or infinite values; expected finite floats")

    @torch.inference_mode()
    def step(
        self, states: list[EpisodeState], images: np.ndarray, proprio: np.ndarray, explain: bool = False
    ) -> BatchStepResult:
        """Advance each episode by one step: images (B, n_cam, H, W, 3) uint8 upright, proprio (B, P)."""
        b = len(states)
        if b == 0:
            raise ValueError("step needs at least one episode")
        self.check_inputs(images, proprio, b)
        dev = self.device
        if dev.type == "cpu":
            # Trained weights drive some activations into denormal floats, which x86 computes far
            # slower: a step of the trained tiny ORC took 17 ms instead of 11.4. Flush them to zero (the
            # CPU's FTZ/DAZ flags are per thread, so set on the thread that steps, every step); the
            # actions do not change (tests/test_policy.py). torch's OpenMP workers copy the flags from
            # this thread once, when they start: a policy built on the thread that steps set them
            # before that (`_flush_denormal_early`); another stepping thread's workers lack them.
            torch.set_flush_denormal(self.flush_denormal)
        img = torch.from_numpy(images).to(dev).permute(0, 1, 4, 2, 3).float().div_(255.0)  # (B, n_cam, 3, H, W)
        prop = torch.from_numpy(np.ascontiguousarray(proprio, dtype=np.float32)).to(dev)
        lengths = [s.language.shape[0] for s in states]
        width = max(lengths)
        language = torch.zeros(b, width, self.cfg.d_model, device=dev)
        valid = torch.zeros(b, width, dtype=torch.bool, device=dev)
        for i, s in enumerate(states):
            language[i, : lengths[i]] = s.language
            valid[i, : lengths[i]] = True
        with self._autocast():
            start = self._start_slots(states)
            out = run_step(self.model, img, start, language, valid, prop)
        actions = self.codec.from_bins(out.bins.cpu()).numpy().astype(np.float32)
        p = out.perception
        new_states = [
            replace(s, step=s.step + 1, slots=None if p.slots is None else p.slots[i].float().clone())
            for i, s in enumerate(states)
        ]
        explanations = self._explain(p) if explain and p.slots is not None else None
        return BatchStepResult(actions=actions, states=new_states, explanations=explanations, language_tokens=lengths)

    def _start_slots(self, states: list[EpisodeState]) -> torch.Tensor | None:
        """(B, K, d): carried slots where the episode has them (and carryover is on), else mu + sigma * noise."""
        if self.cfg.variant == "dense":
            return None
        noise = torch.stack([s.noise for s in states])  # (B, K, d)
        start = self.model.initial_slots(noise)
        if self.cfg.carryover:
            for i, s in enumerate(states):
                if s.slots is not None:
                    start[i] = s.slots
        return start

    @staticmethod
    def _explain(p: Perception) -> list[Explanation]:
        boxes = p.heads.boxes.float().cpu().numpy()
        obj = p.heads.objectness_logits.sigmoid().float().cpu().numpy()
        rel = p.relevance_logits.sigmoid().float().cpu().numpy()
        kept = p.kept.cpu().numpy().astype(np.int64)
        return [Explanation(boxes[i], obj[i], rel[i], kept[i]) for i in range(boxes.shape[0])]
