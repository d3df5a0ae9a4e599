"""Hand orientations for the scripted expert: the rotation that points the gripper a given way (numpy only)."""

from __future__ import annotations

import numpy as np

DOWN = np.array([0.0, 0.0, -1.0])  # the approach axis of a top-down grasp


def hand_rotation(closing_local: np.ndarray, closing_world: np.ndarray, approach_world: np.ndarray) -> np.ndarray:
    """A hand rotation whose approach axis (local z) points along `approach_world` and maps closing_local
    to closing_world (made perpendicular to the approach first)."""
    z_w = np.asarray(approach_world, dtype=float) / (np.linalg.norm(approach_world) + 1e-9)
    c_l = closing_local - closing_local[2] * np.array([0, 0, 1.0])
    c_l /= np.linalg.norm(c_l) + 1e-9
    c_w = np.asarray(closing_world, dtype=float) - np.dot(closing_world, z_w) * z_w
    c_w /= np.linalg.norm(c_w) + 1e-9
    # Orthonormal frames {c, z x c, z} in both spaces; the rotation maps one onto the other.
    local = np.stack([c_l, np.cross([0, 0, 1.0], c_l), [0, 0, 1.0]], axis=1)
    world = np.stack([c_w, np.cross(z_w, c_w), z_w], axis=1)
    return world @ local.T


def axis_angle(rot: np.ndarray) -> np.ndarray:
    """(3,) axis-angle of a rotation matrix."""
    cos = np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    v = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if np.pi - angle < 1e-3:  # near 180 degrees the antisymmetric part vanishes
        axis = np.sqrt(np.clip((np.diag(rot) + 1) / 2, 0, None))
        return axis * angle
    return v / (2 * np.sin(angle)) * angle
