"""The proprioceptive vector the policy sees, built from a LIBERO observation dict (numpy only)."""

from __future__ import annotations

import numpy as np

# eef position xyz (m, robot base frame) + eef orientation as axis-angle xyz (rad) + gripper finger qpos (2)
PROPRIO_DIM = 8
PROPRIO_MEANING = "eef_pos xyz (m), eef axis-angle xyz (rad), gripper finger qpos x2 (m)"
# (low, high) of each entry that a real arm can report, wide on purpose: the eef within 5 m of the robot
# base, an axis-angle component within 2 pi (rounded up: the angle is 2 arccos(w) in [0, 2 pi]), a
# finger within 1 m (a Panda's travels 0.04 m). A value outside is a client bug, not a robot state, and
# would saturate the action instead of failing.
PROPRIO_RANGE: tuple[tuple[float, float], ...] = ((-5.0, 5.0),) * 3 + ((-6.3, 6.3),) * 3 + ((-1.0, 1.0),) * 2


def quat_to_axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    """(4,) quaternion in robosuite's (x, y, z, w) order -> (3,) axis-angle; zero for the identity."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    w = float(np.clip(q[3], -1.0, 1.0))
    den = np.sqrt(1.0 - w * w)
    if den < 1e-8:
        return np.zeros(3)
    return q[:3] * (2.0 * np.arccos(w)) / den


def proprio_from_obs(obs: dict[str, np.ndarray]) -> np.ndarray:
    """(PROPRIO_DIM,) float32 from `robot0_eef_pos`, `robot0_eef_quat` and `robot0_gripper_qpos`."""
    return np.concatenate(
        [obs["robot0_eef_pos"], quat_to_axis_angle(obs["robot0_eef_quat"]), obs["robot0_gripper_qpos"]]
    ).astype(np.float32)
