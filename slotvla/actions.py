"""Action normalisation and binning: OpenVLA's scheme of 256 uniform bins per dimension.

Each of the first six dimensions is mapped to [-1, 1] with the training data's 1st and 99th
percentiles (q01 -> -1, q99 -> +1, clipped); the gripper is already -1 / +1 and is left as is. The
interval [-1, 1] is cut into `bins` equal bins and a bin decodes to its centre.
"""

from __future__ import annotations

import numpy as np
import torch


class ActionCodec:
    """Env-unit actions <-> normalised actions <-> bin indices, for (..., action_dim) arrays."""

    def __init__(self, q01: tuple[float, ...], q99: tuple[float, ...], bins: int = 256):
        self.q01 = torch.tensor(q01, dtype=torch.float32)
        self.q99 = torch.tensor(q99, dtype=torch.float32)
        self.bins = bins
        self.dim = len(q01)

    def normalize(self, actions: torch.Tensor) -> torch.Tensor:
        out = 2 * (actions - self.q01) / (self.q99 - self.q01) - 1
        out[..., -1] = actions[..., -1]  # gripper is not normalised
        return out.clamp(-1, 1)

    def denormalize(self, normalized: torch.Tensor) -> torch.Tensor:
        out = (normalized + 1) / 2 * (self.q99 - self.q01) + self.q01
        out[..., -1] = normalized[..., -1]
        return out

    def to_bins(self, actions: torch.Tensor) -> torch.Tensor:
        """Env-unit actions (..., D) -> bin indices (..., D) int64 in [0, bins)."""
        u = (self.normalize(actions.float()) + 1) / 2 * self.bins
        return u.floor().clamp(0, self.bins - 1).long()

    def from_bins(self, bins: torch.Tensor) -> torch.Tensor:
        """Bin indices (..., D) -> env-unit actions (..., D) at the bin centres."""
        centres = (bins.float() + 0.5) / self.bins * 2 - 1
        return self.denormalize(centres)


def percentiles(actions: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(q01, q99) per dimension of (T, D) training actions; the gripper's pair is fixed to (-1, 1)."""
    q01 = np.quantile(actions, 0.01, axis=0)
    q99 = np.quantile(actions, 0.99, axis=0)
    q01[-1], q99[-1] = -1.0, 1.0
    # a dimension that never moves would divide by zero; give it a unit range around its value
    flat = q99 - q01 < 1e-6
    q01[flat] -= 0.5
    q99[flat] += 0.5
    return tuple(float(x) for x in q01), tuple(float(x) for x in q99)
