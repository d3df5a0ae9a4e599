"""Instruction tokenizers: hashed lower-case words (no files, no network), or the LM's own.

LIBERO instructions use a few hundred distinct words; hashing them into a fixed vocabulary keeps the
tokenizer deterministic across machines and Python runs (crc32, not Python's salted `hash`); the tiny
preset uses it. A model on a pretrained LM (`tokenizer="llm"`) tokenizes OpenVLA's prompt with the
LM's own tokenizer, read from the "llm" base folder, so that the instruction reaches the model through
the LM's embedding table and what the LM knows of language is kept.
"""

from __future__ import annotations

import re
import zlib
from typing import Any

import torch

PAD_ID = 0
BOS_ID = 1
_RESERVED = 2
_WORD = re.compile(r"[a-z0-9]+|[^\sa-z0-9]")


class InstructionTokenizer:
    """Text -> token ids in [0, vocab_size); id 0 pads, id 1 starts every instruction."""

    def __init__(self, vocab_size: int, max_tokens: int):
        if vocab_size <= _RESERVED:
            raise ValueError(f"vocab_size must exceed {_RESERVED}, got {vocab_size}")
        self.vocab_size = vocab_size
        self.max_tokens = max_tokens

    def words(self, text: str) -> list[str]:
        return _WORD.findall(text.lower())

    def encode(self, text: str) -> list[int]:
        """Token ids for one instruction, BOS first; raises if empty or longer than max_tokens."""
        words = self.words(text)
        if not words:
            raise ValueError("instruction is empty; expected a task description such as 'put the bowl on the plate'")
        ids = [BOS_ID] + [_RESERVED + zlib.crc32(w.encode()) % (self.vocab_size - _RESERVED) for w in words]
        if len(ids) > self.max_tokens:
            raise ValueError(f"instruction has {len(ids)} tokens, the model accepts at most {self.max_tokens}")
        return ids

    def batch(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """(ids (B, M) int64 padded with PAD_ID, valid (B, M) bool) for a list of instructions."""
        encoded = [self.encode(t) for t in texts]
        width = max(len(e) for e in encoded)
        ids = torch.full((len(texts), width), PAD_ID, dtype=torch.long)
        for i, e in enumerate(encoded):
            ids[i, : len(e)] = torch.tensor(e)
        return ids, ids != PAD_ID


# OpenVLA's prompt around the instruction (prismatic's PurePromptBuilder for Llama-2)
PROMPT = "In: What action should the robot take to {instruction}?\nOut:"


class LMTokenizer:
    """OpenVLA's prompt through a transformers tokenizer read from a local folder (BOS first, no padding)."""

    def __init__(self, folder: str, max_tokens: int):
        from transformers import AutoTokenizer

        self.tok = AutoTokenizer.from_pretrained(folder, local_files_only=True)
        self.max_tokens = max_tokens

    def encode(self, text: str) -> list[int]:
        """Token ids of the prompt for one instruction; raises if empty or longer than max_tokens."""
        if not text.strip():
            raise ValueError("instruction is empty; expected a task description such as 'put the bowl on the plate'")
        ids = self.tok(PROMPT.format(instruction=text.strip().lower()), add_special_tokens=True)["input_ids"]
        if len(ids) > self.max_tokens:
            raise ValueError(
                f"instruction has {len(ids)} tokens with the prompt, the model accepts at most {self.max_tokens}"
            )
        return list(ids)

    def batch(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """(ids (B, M) int64 right-padded, valid (B, M) bool) for a list of instructions."""
        encoded = [self.encode(t) for t in texts]
        width = max(len(e) for e in encoded)
        ids = torch.zeros((len(texts), width), dtype=torch.long)
        valid = torch.zeros((len(texts), width), dtype=torch.bool)
        for i, e in enumerate(encoded):
            ids[i, : len(e)] = torch.tensor(e)
            valid[i, : len(e)] = True
        return ids, valid


def build_tokenizer(cfg: Any) -> InstructionTokenizer | LMTokenizer:
    """The tokenizer a ModelConfig names: hashed words, or the LM's from its "llm" base folder."""
    if cfg.tokenizer == "llm":
        return LMTokenizer(cfg.bases["llm"]["path"], cfg.max_language_tokens)
    return InstructionTokenizer(cfg.vocab_size, cfg.max_language_tokens)
