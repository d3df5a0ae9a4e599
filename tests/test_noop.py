"""OpenVLA's no-op rule on constructed action sequences."""

from __future__ import annotations

import numpy as np
import pytest

from slotvla.data.noop import is_noop, kept_frames


def _a(*xyz_rot_grip):
    return np.asarray(xyz_rot_grip, dtype=np.float64)


def test_leading_still_actions_are_dropped_even_with_a_gripper_command():
    # Nothing kept yet: only the norm of the first six dimensions decides.
    actions = np.stack([_a(0, 0, 0, 0, 0, 0, -1), _a(0, 0, 0, 0, 0, 0, 1), _a(0.1, 0, 0, 0, 0, 0, -1)])
    assert kept_frames(actions).tolist() == [2]


def test_still_action_with_same_gripper_as_previous_kept_is_dropped():
    actions = np.stack([_a(0.2, 0, 0, 0, 0, 0, -1), _a(0, 0, 0, 0, 0, 0, -1), _a(0, 0, 0, 0, 0, 0, -1)])
    assert kept_frames(actions).tolist() == [0]


def test_gripper_change_is_kept_then_repeats_are_dropped():
    actions = np.stack(
        [
            _a(0.2, 0, 0, 0, 0, 0, -1),
            _a(0, 0, 0, 0, 0, 0, 1),  # closes the gripper: kept
            _a(0, 0, 0, 0, 0, 0, 1),  # same gripper as the kept one: dropped
            _a(0, 0, 0, 0, 0, 0, -1),  # opens: kept
        ]
    )
    assert kept_frames(actions).tolist() == [0, 1, 3]


def test_comparison_is_with_the_previous_kept_action_not_the_previous_action():
    # Frame 2 repeats frame 1's gripper, but frame 1 was dropped; the last kept (frame 0) had -1.
    actions = np.stack([_a(0.3, 0, 0, 0, 0, 0, -1), _a(0, 0, 0, 0, 0, 0, -1), _a(0, 0, 0, 0, 0, 0, 1)])
    assert kept_frames(actions).tolist() == [0, 2]


def test_threshold_is_on_the_norm_of_six_dimensions():
    small = _a(5e-5, 5e-5, 5e-5, 0, 0, 0, -1)  # norm 8.7e-5 < 1e-4
    large = _a(5e-5, 5e-5, 5e-5, 5e-5, 5e-5, 0, -1)  # norm 1.1e-4 >= 1e-4
    prev = _a(1, 0, 0, 0, 0, 0, -1)
    assert is_noop(small, prev)
    assert not is_noop(large, prev)
    assert not is_noop(_a(0, 0, 0, 0, 0, 2e-4, -1), prev)  # rotation counts


def test_rejects_wrong_shape():
    with pytest.raises(ValueError, match="actions"):
        kept_frames(np.zeros(7))
