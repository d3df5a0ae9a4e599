"""An instruction tokenizer that needs no files and no network: hashed lower-case words.

LIBERO instructions use a few hundred distinct words; hashing them into a fixed vocabulary keeps the
tokenizer deterministic across machines and Python runs (crc32, not Python's salted `hash`). A model
backed by a Hugging Face LM still uses this tokenizer: its decoder reads projected embeddings, not
the LM's own vocabulary.
"""

from __future__ import annotations

import re
import zlib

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
