"""OpenVLA's no-op rule for LIBERO demonstrations (numpy only).

An action is a no-op when its first six dimensions have norm below 1e-4 and its gripper command
equals that of the previous *kept* action; with nothing kept yet, the norm test alone decides
(OpenVLA, `experiments/robot/libero/regenerate_libero_dataset.py::is_noop`).
"""

from __future__ import annotations

import numpy as np

NOOP_THRESHOLD = 1e-4


def is_noop(action: np.ndarray, prev_kept: np.ndarray | None, threshold: float = NOOP_THRESHOLD) -> bool:
    """Whether `action` (7,) adds nothing after `prev_kept` (the last action kept, or None)."""
    still = float(np.linalg.norm(np.asarray(action)[:-1])) < threshold
    if prev_kept is None:
        return still
    return still and action[-1] == prev_kept[-1]


def kept_frames(actions: np.ndarray, threshold: float = NOOP_THRESHOLD) -> np.ndarray:
    """Indices (K,) of the actions (T, 7) that survive the no-op rule, in order."""
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[1] < 2:
        raise ValueError(f"actions: expected shape (T, 7), got {actions.shape}")
    kept: list[int] = []
    for t, a in enumerate(actions):
        if not is_noop(a, actions[kept[-1]] if kept else None, threshold):
            kept.append(t)
    return np.asarray(kept, dtype=np.int64)
