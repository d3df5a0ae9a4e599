"""A constructed stand-in for LiberoPlusWindows (same item contract), for fast training-loop tests.

Each episode shows three coloured rectangles drifting over a grey background; boxes and masks are
exact, ids are stable, the first two objects are task-relevant, and the action is the first
object's motion, so that both stages have something learnable. Tests of the real data use the real
dataset; this one only makes loop mechanics (resume, freezing) cheap to test.
"""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

COLOURS = torch.tensor([[0.9, 0.1, 0.1], [0.1, 0.8, 0.2], [0.2, 0.3, 0.9]])


class ToyWindows(Dataset):
    """`episodes` episodes of `length` frames, windows of `window` consecutive frames, size x size."""

    def __init__(self, episodes: int = 4, length: int = 8, window: int = 3, size: int = 128, seed: int = 0):
        self.window, self.size, self.length = window, size, length
        g = torch.Generator().manual_seed(seed)
        self.start = torch.rand(episodes, 3, 2, generator=g) * 0.5 + 0.2  # (E, obj, xy) centres
        self.velocity = (torch.rand(episodes, 3, 2, generator=g) - 0.5) * 0.04
        self.half = torch.rand(episodes, 3, 2, generator=g) * 0.06 + 0.06
        self.items = [(e, t) for e in range(episodes) for t in range(length - window + 1)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        e, t0 = self.items[i]
        t_len, s, g_pad = self.window, self.size, 4
        images = torch.full((t_len, 3, s, s), 0.5)
        boxes = torch.zeros(t_len, g_pad, 4)
        masks = torch.zeros(t_len, g_pad, s, s, dtype=torch.bool)
        valid = torch.zeros(t_len, g_pad, dtype=torch.bool)
        ids = torch.zeros(t_len, g_pad, dtype=torch.long)
        relevant = torch.zeros(t_len, g_pad, dtype=torch.bool)
        actions = torch.zeros(t_len, 7)
        for k in range(t_len):
            t = t0 + k
            for j in range(3):
                c = (self.start[e, j] + self.velocity[e, j] * t).clamp(0.15, 0.85)
                lo = ((c - self.half[e, j]) * s).long().clamp(0, s - 1)
                hi = ((c + self.half[e, j]) * s).long().clamp(1, s)
                masks[k, j, lo[1] : hi[1], lo[0] : hi[0]] = True
                images[k][:, masks[k, j]] = COLOURS[j][:, None]
                x0, y0, x1, y1 = lo[0] / s, lo[1] / s, hi[0] / s, hi[1] / s
                boxes[k, j] = torch.tensor([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0])
                valid[k, j], ids[k, j], relevant[k, j] = True, j + 1, j < 2
            actions[k, :2] = self.velocity[e, 0] * 10
            actions[k, 6] = 1.0 if e % 2 else -1.0
        return {
            "images": images,
            "boxes": boxes,
            "box_valid": valid,
            "masks": masks,
            "instance_ids": ids,
            "relevant": relevant,
            "actions": actions,
            "proprio": torch.zeros(t_len, 8),
            "instruction": "put the red block on the green block" if e % 2 else "pick up the red block",
            "episode_key": f"toy/{e}",
        }

    def actions(self) -> torch.Tensor:
        return torch.cat([self[i]["actions"] for i in range(len(self))])


def collate(items: list[dict]) -> dict:
    """Stack tensors; strings become lists (the dataset contract's collate)."""
    out = {}
    for key, value in items[0].items():
        out[key] = [it[key] for it in items] if isinstance(value, str) else torch.stack([it[key] for it in items])
    return out
