"""Geometry of the expert's non-grasping skills and hand orientations (numpy only, no simulator)."""

from __future__ import annotations

import numpy as np

from slotvla.libero.articulated import inside_region, knob_contact, region_goal, rotate2
from slotvla.libero.rotations import DOWN, axis_angle, hand_rotation


def test_region_goal_is_the_nearest_point_of_the_shrunk_region():
    center, half = np.array([-0.05, 0.21]), np.array([0.04, 0.04])
    # The plate starts below and to the right of the stove-front region: aim at the region's near corner.
    goal = region_goal(np.array([0.05, -0.02]), center, half, inset=0.02)
    np.testing.assert_allclose(goal, [-0.03, 0.19])
    assert inside_region(goal, center, half, inset=0.012)
    # Already inside: the object's own position is the goal (no push needed).
    np.testing.assert_allclose(region_goal(np.array([-0.05, 0.22]), center, half, inset=0.02), [-0.05, 0.22])
    assert not inside_region(np.array([-0.005, 0.21]), center, half, inset=0.012)  # inside, but near the edge


def test_knob_contact_sits_behind_the_handle_for_the_turning_direction():
    anchor, radial = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    # Turning +z moves a point on +x toward +y, so the fingertip waits on the -y side of the handle.
    p = knob_contact(anchor, radial, radius=0.03, offset=0.02, turn_sign=1.0)
    np.testing.assert_allclose(p, [0.03, -0.02])
    # A knob whose axis points down turns the other way round.
    np.testing.assert_allclose(knob_contact(anchor, radial, 0.03, 0.02, turn_sign=-1.0), [0.03, 0.02])
    np.testing.assert_allclose(rotate2(radial, np.pi / 2), [0.0, 1.0], atol=1e-6)


def test_hand_rotation_points_the_approach_axis_and_the_fingers():
    closing_local = np.array([1.0, 0.0, 0.0])  # the fingers close along the grip site's x
    approach = np.array([0.0, -np.cos(0.4), -np.sin(0.4)])  # into a cabinet, tilted down
    rot = hand_rotation(closing_local, np.array([1.0, 0.0, 0.0]), approach)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
    assert np.isclose(np.linalg.det(rot), 1.0)
    np.testing.assert_allclose(rot @ [0, 0, 1.0], approach, atol=1e-6)  # local z is the approach axis
    np.testing.assert_allclose(rot @ closing_local, [1.0, 0.0, 0.0], atol=1e-6)
    # A closing axis that is not perpendicular to the approach is projected, not ignored.
    tilted = hand_rotation(closing_local, np.array([1.0, 0.0, -0.5]), DOWN)
    np.testing.assert_allclose(tilted @ closing_local, [1.0, 0.0, 0.0], atol=1e-6)


def test_axis_angle_inverts_a_known_rotation():
    angle = 0.7
    rot_z = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1.0]])
    np.testing.assert_allclose(axis_angle(rot_z), [0, 0, angle], atol=1e-6)
    np.testing.assert_allclose(axis_angle(np.eye(3)), np.zeros(3))
    flip = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x, where the antisymmetric part vanishes
    np.testing.assert_allclose(np.abs(axis_angle(flip)), [np.pi, 0, 0], atol=1e-6)
