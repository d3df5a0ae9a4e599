"""Training windows over LIBERO+ files: T consecutive kept frames of one episode, read lazily.

The index (which episode, which start frame) is built from file metadata alone; frames are read from
HDF5 only when an item is asked for, one chunk per frame, so a dataset of many GB costs little memory.
Each process opens its own file handles (h5py handles do not survive a fork).
"""

from __future__ import annotations

import json
import os
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset


@dataclass(frozen=True)
class _Episode:
    name: str  # "SUITE/TASK/demo_N", prefixed by its root's folder name beyond the first root
    path: str
    key: str  # "demo_N" inside the file
    frames: int
    instruction: str
    relevant: tuple[bool, ...]


def _is_val(episode_key: str, val_fraction: float) -> bool:
    """A fixed split by a hash of the episode's name, so annotating more demos never moves old ones."""
    return (zlib.crc32(episode_key.encode()) % 1000) < 1000 * val_fraction


class LiberoPlusWindows(Dataset):
    """Windows of `window` consecutive kept frames; see docs/dev/CONTRACTS.md for the item layout.

    root: folder of SUITE/TASK.hdf5 files written by `slotvla annotate`, or several (a list, or one string
    joined by commas: clean demos and noisy ones, `docs/data.md#noise-injection`). suites: only these
    (default all found). split: "train", "val" or "all" (episodes hashed into val with `val_fraction`).
    stride: distance between window starts. max_objects: pad G to this (default: the most objects in
    any file found).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        window: int = 4,
        suites: list[str] | tuple[str, ...] | None = None,
        split: str = "train",
        val_fraction: float = 0.1,
        stride: int = 1,
        max_objects: int | None = None,
    ):
        import h5py

        if split not in ("train", "val", "all"):
            raise ValueError(f"split={split!r}: expected 'train', 'val' or 'all'")
        if window < 1 or stride < 1:
            raise ValueError(f"window={window}, stride={stride}: both must be >= 1")
        # one root, several joined by commas, or a list of them
        listed = root.split(",") if isinstance(root, str) else [root] if isinstance(root, os.PathLike) else list(root)
        roots = [Path(os.fspath(r)) for r in listed]
        if len({r.name for r in roots}) != len(roots):
            raise ValueError(f"data roots {', '.join(map(str, roots))}: expected folders with distinct names")
        self.roots, self.window = roots, window
        # The first root's episodes keep their plain names (so its train/val split never moves); a later
        # root's are prefixed by its folder name, so that demo_0 of two roots are two episodes.
        files = []
        for i, r in enumerate(roots):
            found = [f for f in sorted(r.glob("*/*.hdf5")) if suites is None or f.parent.name in suites]
            if not found:  # a missing noisy root must not quietly leave a clean-only training
                only = f" for suites {', '.join(suites)}" if suites is not None else ""
                raise FileNotFoundError(f"no LIBERO+ files (SUITE/TASK.hdf5){only} under {r}")
            files += [(f, "" if i == 0 else f"{r.name}:") for f in found]
        self.episodes: list[_Episode] = []
        most = 0
        for f, prefix in files:
            # No lock: `slotvla annotate` may be appending other episodes; only complete ones are read.
            with h5py.File(f, "r", locking=False) as h:
                objects = json.loads(h.attrs["objects"])
                relevant = tuple(json.loads(h.attrs["relevant"]))
                most = max(most, len(objects))
                for key, g in h.get("data", {}).items():
                    if not g.attrs.get("complete", False):
                        continue
                    name = f"{prefix}{f.parent.name}/{f.stem}/{key}"
                    if split != "all" and _is_val(name, val_fraction) != (split == "val"):
                        continue
                    frames = int(g["actions"].shape[0])
                    self.episodes.append(_Episode(name, str(f), key, frames, str(h.attrs["instruction"]), relevant))
                self.image_size = int(h.attrs["image_size"])
        self.max_objects = most if max_objects is None else max_objects
        if most > self.max_objects:
            raise ValueError(f"max_objects={max_objects}: a file has {most} objects")
        # (episode index, start frame) of every window
        self.index = [
            (e, s) for e, ep in enumerate(self.episodes) for s in range(0, ep.frames - window + 1, stride)
        ]
        self._handles: dict[str, object] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.index)

    def _file(self, path: str):
        if os.getpid() != self._pid:  # a DataLoader worker: drop handles inherited from the parent
            self._handles, self._pid = {}, os.getpid()
        if path not in self._handles:
            import h5py

            self._handles[path] = h5py.File(path, "r", locking=False)
        return self._handles[path]

    def __getitem__(self, i: int) -> dict:
        e, s = self.index[i]
        ep = self.episodes[e]
        g = self._file(ep.path)["data"][ep.key]
        t = slice(s, s + self.window)
        T, G = self.window, self.max_objects
        rgb = np.asarray(g["rgb"][t])  # (T, H, W, 3) uint8
        ids = np.asarray(g["instance"][t])  # (T, H, W) uint8
        n = g["boxes"].shape[1]
        boxes = np.zeros((T, G, 4), dtype=np.float32)
        boxes[:, :n] = g["boxes"][t]
        valid = np.zeros((T, G), dtype=bool)
        valid[:, :n] = g["box_valid"][t]
        obj_ids = np.arange(1, G + 1, dtype=np.int64)  # (G,) object g has id g + 1 in every frame
        masks = ids[:, None] == obj_ids[None, :, None, None].astype(ids.dtype)  # (T, G, H, W)
        instance_ids = np.where(np.arange(G) < n, obj_ids, 0)[None].repeat(T, 0)  # (T, G), 0 = padding
        relevant = np.zeros(G, dtype=bool)
        relevant[:n] = ep.relevant
        return {
            "images": torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0,  # (T, 3, H, W)
            "boxes": torch.from_numpy(boxes),
            "box_valid": torch.from_numpy(valid),
            "masks": torch.from_numpy(masks),
            "instance_ids": torch.from_numpy(instance_ids),
            "relevant": torch.from_numpy(relevant[None].repeat(T, 0)),  # (T, G)
            "actions": torch.from_numpy(np.asarray(g["actions"][t], dtype=np.float32)),  # (T, 7)
            "proprio": torch.from_numpy(np.asarray(g["proprio"][t], dtype=np.float32)),  # (T, 8)
            "instruction": ep.instruction,
            "episode_key": ep.name,
        }

    def frames(self, key: str, width: int) -> np.ndarray:
        """(N, width) float32: per-frame `key` ("actions", "proprio") of every kept frame of the split's
        episodes, read without touching the images (for the normalisers' statistics)."""
        out = [np.asarray(self._file(ep.path)["data"][ep.key][key], dtype=np.float32) for ep in self.episodes]
        return np.concatenate(out) if out else np.zeros((0, width), np.float32)

    def actions(self) -> np.ndarray:
        """(N, 7) float32: every kept action of the split's episodes (for q01/q99 statistics)."""
        return self.frames("actions", 7)

    def proprio(self) -> np.ndarray:
        """(N, P) float32: every kept proprio vector of the split's episodes (for its mean / std)."""
        return self.frames("proprio", 8)


def collate(items: list[dict]) -> dict:
    """Stack items into a batch: tensors gain a leading B axis, strings become lists."""
    out: dict = {}
    for key, value in items[0].items():
        if isinstance(value, torch.Tensor):
            out[key] = torch.stack([it[key] for it in items])
        else:
            out[key] = [it[key] for it in items]
    return out
