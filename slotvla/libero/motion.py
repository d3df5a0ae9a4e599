"""How the scripted skills drive the Panda hand: one OSC_POSE action toward a goal, waypoints given up
when the hand stalls, and where the hand fits round a bowl's rim (numpy only).

Both kinds of skill use it: the grasping ones of `expert.py` and those of `articulated.py` that move
things without a grasp. A `Hand` is made for each episode from its live `Scene`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slotvla.libero.rotations import DOWN, axis_angle, hand_rotation
from slotvla.libero.scene import Scene

OPEN, CLOSE = -1.0, 1.0  # the gripper's action
# OSC_POSE maps an action of 1.0 to 0.05 m and 0.5 rad of set-point motion (the controller's output_max).
POS_SCALE, ROT_SCALE = 0.05, 0.5
# the Panda hand's box around the grip site: half its length along the closing axis, half its width across
# it, and from how far above the grip site to how high it reaches
HAND_HALF_LENGTH, HAND_HALF_WIDTH, HAND_ABOVE_SITE, HAND_HEIGHT = 0.10, 0.035, 0.024, 0.13
STALL_STEPS = 12  # a waypoint is given up when the hand came less than 2 mm closer in this many steps


def stalled(errors: list[float], window: int = STALL_STEPS) -> bool:
    """Whether the last `window` distances to a goal (one per step, oldest first) shrank by less than 2 mm."""
    return len(errors) > window and errors[-window - 1] - errors[-1] < 0.002


@dataclass(frozen=True)
class ExpertConfig:
    """Gains and margins of the scripted expert (metres, radians, steps)."""

    pos_gain: float = 1.0  # action = gain * error / POS_SCALE, before clipping
    max_speed: float = 1.0  # clip of the position action
    rot_gain: float = 1.0
    tol: float = 0.008  # a waypoint is reached within this distance
    approach_height: float = 0.08  # above the object's top before descending
    grasp_depth: float = 0.03  # how far below the object's top the fingers close
    floor_clearance: float = 0.012  # the grip site stays this far above the object's bottom
    close_steps: int = 14
    open_steps: int = 12
    clearance: float = 0.05  # the carried object's bottom stays this far above the target's top
    release_height: float = 0.02  # release when the object's bottom is this far above the target
    waypoint_steps: int = 120  # give up on a waypoint after this many steps
    retries: int = 2
    step_tries: int = 2  # passes through the plan, each running the steps whose predicate does not hold


class Hand:
    """The robot's hand in one episode: actions that move its grip site and turn it, and the measured
    axis its fingers close along. Made after the episode's initial state is set (see `ScriptedExpert.reset`)."""

    def __init__(self, scene: Scene, config: ExpertConfig):
        self.scene = scene
        self.config = config
        self.closing_local = self._finger_axis_local()  # (3,) the fingers' closing axis, grip site frame
        self.home_rot = scene.eef_rot()  # (3, 3) the hand at the start: its wrist is mid-range

    def _finger_axis_local(self) -> np.ndarray:
        """The fingers' closing axis in the grip site's frame (measured, so no gripper model is assumed)."""
        sim = self.scene.sim
        left = np.array(sim.data.body_xpos[sim.model.body_name2id("gripper0_leftfinger")])
        right = np.array(sim.data.body_xpos[sim.model.body_name2id("gripper0_rightfinger")])
        d = left - right
        return self.scene.eef_rot().T @ (d / (np.linalg.norm(d) + 1e-9))

    # --- pointing down ---------------------------------------------------------------------------
    def move(self, goal: np.ndarray, gripper: float, closing, tol: float | None = None):
        """Step toward `goal` until within `tol`, or until the hand stalls (blocked by contact or reach)."""
        tol = self.config.tol if tol is None else tol
        errors: list[float] = []
        for _ in range(self.config.waypoint_steps):
            err = float(np.linalg.norm(goal - self.scene.eef_pos()))
            if err < tol:
                return
            errors.append(err)
            if stalled(errors):
                return
            yield self.toward(goal, gripper, closing)

    def toward(self, goal: np.ndarray, gripper: float, closing) -> np.ndarray:
        """One action that moves the grip site toward `goal`, pointing down, fingers closing along `closing`."""
        return self.action(goal, self.rot_error(closing), gripper)

    def hold(self, gripper: float) -> np.ndarray:
        """One action that keeps the grip site where it is, pointing down, and sets the gripper."""
        return np.r_[np.zeros(3), np.clip(self.rot_error(None) / ROT_SCALE, -1, 1), gripper]

    def rot_error(self, closing) -> np.ndarray:
        """World-frame axis-angle from the current hand rotation to the desired one.

        The fingers are symmetric, so `closing` and its opposite are the same grasp: the nearer is taken."""
        rot = self.scene.eef_rot()
        current = rot @ self.closing_local
        current_h = current[:2] / (np.linalg.norm(current[:2]) + 1e-9)
        want = current_h if closing is None else np.asarray(closing, dtype=float)
        if float(np.dot(want, current_h)) < 0:
            want = -want
        desired = hand_rotation(self.closing_local, np.r_[want, 0.0], DOWN)
        return axis_angle(desired @ rot.T)

    # --- tilted (fingers closed: these skills push, they never grasp) ----------------------------
    def move_pose(self, goal, approach, closing, tol: float, rot_tol: float = 0.08):
        """Step toward a position and a tilted hand orientation until both are reached or the hand stalls."""
        errors: list[float] = []
        for _ in range(self.config.waypoint_steps):
            err = float(np.linalg.norm(goal - self.scene.eef_pos()))
            if err < tol and np.linalg.norm(self.pose_rot_error(approach, closing)) < rot_tol:
                return
            errors.append(err)
            # twice the stall window of `move`: a tilted hand turns while it moves, so it is given longer
            if stalled(errors, 2 * STALL_STEPS) and err < 0.05:
                return
            yield self.toward_pose(goal, approach, closing)

    def toward_pose(self, goal, approach, closing) -> np.ndarray:
        """One action toward `goal` with the fingers pointing along `approach`, closing along `closing`."""
        return self.action(goal, self.pose_rot_error(approach, closing), CLOSE)

    def pose_rot_error(self, approach, closing) -> np.ndarray:
        """World-frame axis-angle from the current hand rotation to the tilted one."""
        rot = self.scene.eef_rot()
        return axis_angle(hand_rotation(self.closing_local, closing, approach) @ rot.T)

    def action(self, goal: np.ndarray, rot_error: np.ndarray, gripper: float) -> np.ndarray:
        """One OSC_POSE action: the grip site toward `goal`, the hand turned by `rot_error` (world axis-angle)."""
        cfg = self.config
        dpos = np.clip(cfg.pos_gain * (goal - self.scene.eef_pos()) / POS_SCALE, -cfg.max_speed, cfg.max_speed)
        drot = np.clip(cfg.rot_gain * rot_error / ROT_SCALE, -1.0, 1.0)
        return np.r_[dpos, drot, gripper]

    # --- where the hand fits ---------------------------------------------------------------------
    def rim_sides(self, obj: str, box, center: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Radial directions, nearest the hand's side first, in which a bowl standing at `center` could be
        grasped by its rim: those whose outside finger has a free way down, and those whose hand has too."""
        cfg, sc = self.config, self.scene
        radius = min(box.size[0], box.size[1]) / 2
        toward_hand = sc.eef_pos()[:2] - center
        base = np.arctan2(toward_hand[1], toward_hand[0])
        z_lo = max(box.hi[2] - cfg.grasp_depth, box.lo[2] + cfg.floor_clearance) - 0.01
        z_hi = box.hi[2] + cfg.approach_height
        angles = [base + np.deg2rad(30 * ((k + 1) // 2) * (1 if k % 2 else -1)) for k in range(12)]  # 0, +-30, ...
        fingers_free, hand_free = [], []
        for angle in angles:
            radial = np.array([np.cos(angle), np.sin(angle)])
            across = np.array([-radial[1], radial[0]])
            outer = center + radial * (radius + 0.025)  # where the outside finger goes down
            if not sc.column_free((outer - across * 0.01, outer, outer + across * 0.01), z_hi, z_lo, obj):  # 2 cm
                continue
            fingers_free.append(radial)
            grip = center + radial * (radius - 0.015)
            # The hand is about 20 cm along the closing axis and 7 cm across, from 2.4 cm above the grip site
            # up, and is swept from above the approach height down to the grasp; a 1 cm grid of rays finds a
            # drawer's half-centimetre front panel.
            along = np.linspace(-HAND_HALF_LENGTH, HAND_HALF_LENGTH, 21)
            width = np.linspace(-HAND_HALF_WIDTH, HAND_HALF_WIDTH, 8)
            footprint = [grip + radial * a + across * b for a in along for b in width]
            if sc.column_free(footprint, z_hi + HAND_HEIGHT, z_lo + 0.01 + HAND_ABOVE_SITE, obj):
                hand_free.append(radial)
        return fingers_free, hand_free
