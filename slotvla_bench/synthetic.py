"""The serving benchmark's synthetic episodes: random frames for the server's cameras, one instruction."""

from __future__ import annotations

import numpy as np
from slotvla_client import PolicyClient

INSTRUCTION = "put the black bowl on the plate"


def synthetic_episodes(info, episodes: int, frames: int, seed: int = 0) -> list[tuple[list[dict], np.ndarray]]:
    """Per episode: `frames` random upright images per camera and (frames, proprio_dim) proprio vectors,
    cycled over steps. `info` is the server's ModelInfo."""
    rng = np.random.default_rng(seed)
    size = info.image_size
    obs = []
    for _ in range(episodes):
        imgs = [
            {cam: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for cam in info.cameras} for _ in range(frames)
        ]
        prop = rng.normal(0, 0.1, (frames, info.proprio_dim)).astype(np.float32)
        obs.append((imgs, prop))
    return obs


def open_episode(client: PolicyClient, stream: bool, seed: int):
    """An episode of the bench's instruction: steps by StreamEpisode (`stream`) or by unary Act."""
    return (client.stream_episode if stream else client.start_episode)(INSTRUCTION, seed=seed)
