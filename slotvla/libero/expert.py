"""A scripted LIBERO expert that reads the simulator's privileged state (numpy only, no rendering).

It solves pick-and-place goals (`on`/`in`), opens drawers, turns on stoves and pushes a dish too wide
to grasp into a table region, through the env's own OSC_POSE controller, so its actions are the same
7-D deltas a learned policy emits. Each skill is a generator that looks at the live scene every step
and yields one action, which keeps the closed loop (objects slip, the arm lags the set point) in one
readable place. Grasping skills are here; those that move things without a grasp (hook a drawer, push
a knob round, slide a dish or a bowl) are in `articulated.py`.

Contract (docs/dev/CONTRACTS.md):

    expert = ScriptedExpert.for_task(task_spec, env)   # raises UnsupportedTask
    expert.reset(obs)                                  # after the initial state is set
    action = expert.act(obs)                           # (7,) float64 in env units
    expert.cameras                                     # ()
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from slotvla.libero.articulated import Drawer, Knob, nudge, nudge_shift, open_drawer, push_to_region, turn_on_knob
from slotvla.libero.goals import OpenDrawer, PickPlace, Step, TurnOn, UnsupportedTask, plan_from_goal
from slotvla.libero.rotations import DOWN, axis_angle, hand_rotation
from slotvla.libero.scene import Scene

__all__ = ["ExpertConfig", "ScriptedExpert", "UnsupportedTask"]

OPEN, CLOSE = -1.0, 1.0
# OSC_POSE maps an action of 1.0 to 0.05 m and 0.5 rad of set-point motion (the controller's output_max).
POS_SCALE, ROT_SCALE = 0.05, 0.5
MAX_GRASP_WIDTH = 0.075  # the Panda's fingers open to about 8 cm
HAND_HALF_LENGTH, HAND_ABOVE_SITE, HAND_HEIGHT = 0.10, 0.024, 0.13  # the Panda hand's box around the grip site
STALL_STEPS = 12  # a waypoint is given up when the hand came less than 2 mm closer in this many steps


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


class ScriptedExpert:
    """Closed-loop scripted policy for one task in one env; see the module docstring for the contract."""

    cameras: tuple[str, ...] = ()

    def __init__(self, env, plan: list[Step], config: ExpertConfig | None = None):
        self.env = env
        self.plan = plan
        self.config = config or ExpertConfig()
        self.scene = Scene(env)
        self._skills: Iterator[np.ndarray] | None = None
        self._push: set[PickPlace] = set()  # steps whose object is pushed, not carried
        self.phase = "idle"

    @classmethod
    def for_task(cls, task, env, config: ExpertConfig | None = None) -> ScriptedExpert:
        """An expert for `task` (a TaskSpec) acting in `env`; UnsupportedTask if no plan exists."""
        inner = env.env if hasattr(env, "env") else env
        plan = plan_from_goal(inner.parsed_problem["goal_state"])
        for step in plan:
            if isinstance(step, PickPlace) and step.obj not in inner.obj_body_id:
                raise UnsupportedTask(f"task {task.name!r}: object {step.obj!r} has no body to grasp")
        expert = cls(env, plan, config)
        for step in plan:
            if isinstance(step, PickPlace) and "bowl" not in step.obj:
                ext, rot = expert.scene.local_extents(step.obj)
                widths = [2 * ext[i] for i in range(3) if abs(rot[2, i]) < 0.7]
                if widths and min(widths) > MAX_GRASP_WIDTH:
                    if not (step.relation == "on" and _is_table_region(step.target)):
                        raise UnsupportedTask(
                            f"task {task.name!r}: {step.obj!r} is {min(widths):.2f} m across at its narrowest, "
                            f"wider than the open gripper ({MAX_GRASP_WIDTH} m), and {step.target!r} is not a "
                            "table region it could be pushed to"
                        )
                    expert._push.add(step)  # too wide to grasp: slid along the table instead
            if isinstance(step, TurnOn):
                Knob.of(expert.scene, step.fixture)  # raises UnsupportedTask for a fixture without a knob
            if isinstance(step, OpenDrawer):
                Drawer.of(expert.scene, step.region)  # likewise for a region without a drawer joint
            if isinstance(step, PickPlace) and _is_drawer_region(step.target):
                Drawer.of(expert.scene, step.target)
        return expert

    def reset(self, obs=None) -> None:
        """Start the plan from the current simulator state (call after set_init_state)."""
        self.scene = Scene(self.env)
        self._closing_local = self._finger_axis_local()
        self.home_rot = self.scene.eef_rot()  # (3, 3) the hand at the start: its wrist is mid-range
        self._skills = self._run_plan()
        self.phase = "start"

    def act(self, obs=None) -> np.ndarray:
        """The next (7,) action: delta position, delta axis-angle (both scaled to [-1, 1]), gripper."""
        if self._skills is None:
            self.reset(obs)
        return next(self._skills)

    # --- plan ------------------------------------------------------------------------------------
    def _run_plan(self) -> Iterator[np.ndarray]:
        for step in self.plan:
            if step in self._push:
                yield from push_to_region(self, step)
            elif isinstance(step, PickPlace):
                yield from self._pick_place(step)
            elif isinstance(step, OpenDrawer):
                yield from self._open_drawer(step)
            elif isinstance(step, TurnOn):
                yield from self._turn_on(step)
        self.phase = "done"
        while True:
            yield self._hold(OPEN)

    # --- skills ----------------------------------------------------------------------------------
    def _pick_place(self, step: PickPlace) -> Iterator[np.ndarray]:
        if step.relation == "in" and _is_drawer_region(step.target) and not self._drawer_open(step.target):
            # Open, the drawer may overhang the object; if it leaves no side to grasp from, slide the
            # object out from under it first (planned with the drawer looked at as if open).
            drawer = Drawer.of(self.scene, step.target)
            with self.scene.joint_at(drawer.joint, drawer.open_qpos):
                shift = nudge_shift(self, step.obj) if "bowl" in step.obj else None
            if shift is not None and np.any(shift):
                yield from nudge(self, step.obj, shift)
            yield from self._open_drawer(OpenDrawer(step.target))
        for _ in range(self.config.retries + 1):
            held = yield from self._pick(step.obj)
            if held and (yield from self._place(step)):
                return

    def _pick(self, obj: str):
        """Grasp `obj` from above and lift it; returns whether it came up with the hand."""
        cfg, sc = self.config, self.scene
        self.phase = f"pick {obj}"
        box = sc.box(obj)
        grasp_xy, closing = self._grasp_xy_and_axis(obj, box)
        grasp_z = max(box.hi[2] - cfg.grasp_depth, box.lo[2] + cfg.floor_clearance)
        above = max(box.hi[2] + cfg.approach_height, sc.eef_pos()[2])
        yield from self._move(np.r_[sc.eef_pos()[:2], above], OPEN, closing, tol=0.03)
        yield from self._move(np.r_[grasp_xy, above], OPEN, closing)
        yield from self._move(np.r_[grasp_xy, grasp_z], OPEN, closing, tol=0.005)
        for _ in range(cfg.close_steps):
            yield self._toward(np.r_[grasp_xy, grasp_z], CLOSE, closing)
        z0 = sc.box(obj).lo[2]
        lift = np.r_[sc.eef_pos()[:2], grasp_z + 0.08]
        yield from self._move(lift, CLOSE, closing, tol=0.02)
        return sc.box(obj).lo[2] > z0 + 0.03 and sc.finger_gap() > 0.002

    def _place(self, step: PickPlace):
        """Carry the held object over the target, lower and release it; False if it slipped on the way."""
        cfg, sc = self.config, self.scene
        self.phase = f"place {step.obj} {step.relation} {step.target}"
        target_xy, target_top = self._target_point(step)
        below = sc.eef_pos()[2] - sc.box(step.obj).lo[2]  # hand height above the held object's bottom
        carry_z = max(sc.eef_pos()[2], target_top + cfg.clearance + below)
        grip = sc.eef_pos() - sc.body_pos(step.obj)  # the held object's offset from the hand
        yield from self._move(np.r_[sc.eef_pos()[:2], carry_z], CLOSE, None, tol=0.02)
        for _ in range(cfg.waypoint_steps * 2):
            offset = sc.eef_pos()[:2] - sc.body_pos(step.obj)[:2]
            if np.linalg.norm(sc.eef_pos() - sc.body_pos(step.obj) - grip) > 0.04:
                # Dropped: the object no longer moves with the hand (chasing it would run away).
                for _ in range(cfg.open_steps):
                    yield self._hold(OPEN)
                return False
            goal = np.r_[target_xy + offset, carry_z]
            if np.linalg.norm(goal - sc.eef_pos()) < cfg.tol:
                break
            yield self._toward(goal, CLOSE, None)
        release = target_top + cfg.release_height + (0.02 if step.relation == "in" else 0.0)
        for _ in range(cfg.waypoint_steps):
            if sc.box(step.obj).lo[2] <= release:
                break
            offset = sc.eef_pos()[:2] - sc.body_pos(step.obj)[:2]
            yield self._toward(np.r_[target_xy + offset, release + below - 0.01], CLOSE, None)
        for _ in range(cfg.open_steps):
            yield self._hold(OPEN)
        yield from self._move(sc.eef_pos() + np.r_[0, 0, 0.08], OPEN, None, tol=0.02)
        return True

    def _open_drawer(self, step: OpenDrawer) -> Iterator[np.ndarray]:
        # Not grasped: from above the cabinet's top and the next handle leave no room for a finger behind
        # the bar, and turned sideways the hand hits what stands in front; so the fingertips hook it.
        yield from open_drawer(self, step)

    def _turn_on(self, step: TurnOn) -> Iterator[np.ndarray]:
        # Not grasped: the tick marks round the dial keep the fingertips above the pointer, so the
        # closed fingers push the handle's tall end round instead (articulated.turn_on_knob).
        yield from turn_on_knob(self, step)

    # --- geometry --------------------------------------------------------------------------------
    def _grasp_xy_and_axis(self, obj: str, box) -> tuple[np.ndarray, np.ndarray]:
        """Where to put the fingers (xy) and along which horizontal axis they close."""
        sc = self.scene
        if "bowl" in obj:
            # A bowl is grasped by its rim: one finger inside, one outside, closing along the radius.
            return self._rim_grasp(obj, box)
        ext, rot = sc.local_extents(obj)
        horizontal = [i for i in range(3) if abs(rot[2, i]) < 0.7]
        if not horizontal:
            return box.center[:2], np.array([1.0, 0.0])
        i = min(horizontal, key=lambda k: ext[k])
        axis = rot[:2, i] / (np.linalg.norm(rot[:2, i]) + 1e-9)
        return box.center[:2], axis

    def _rim_grasp(self, obj: str, box) -> tuple[np.ndarray, np.ndarray]:
        """The rim point to grasp and the radial closing axis: the side nearest the hand whose outer
        finger has a free way down (a drawer wall or a neighbour can stand right beside a bowl) and,
        where some side allows it, whose hand has one too (an opened drawer can overhang the bowl)."""
        center = box.center[:2]
        radius = min(box.size[0], box.size[1]) / 2
        fingers_free, hand_free = self._rim_sides(obj, box, center)
        toward_hand = self.scene.eef_pos()[:2] - center
        choice = (hand_free or fingers_free or [toward_hand / (np.linalg.norm(toward_hand) + 1e-9)])[0]
        return center + choice * (radius - 0.015), choice

    def _rim_sides(self, obj: str, box, center: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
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
            footprint = [grip + radial * a + across * b for a in along for b in np.linspace(-0.035, 0.035, 8)]
            if sc.column_free(footprint, z_hi + HAND_HEIGHT, z_lo + 0.01 + HAND_ABOVE_SITE, obj):
                hand_free.append(radial)
        return fingers_free, hand_free

    def _target_point(self, step: PickPlace) -> tuple[np.ndarray, float]:
        """The target's xy (where the object's body goes) and the height of its top surface."""
        sc, name = self.scene, step.target
        if sc.has_body(name):
            return sc.body_pos(name)[:2], float(sc.box(name).hi[2])
        pos = sc.site_pos(name)
        if _is_drawer_region(name):  # the drawer's walls, not the region's middle: the carried object clears them
            return pos[:2], Drawer.of(sc, name).top()
        owner = next((b for b in sorted(sc.env.obj_body_id, key=len, reverse=True) if name.startswith(b)), None)
        if owner is not None and name.endswith("contain_region"):
            return pos[:2], float(sc.box(owner).hi[2])
        return pos[:2], float(pos[2])

    def _drawer_open(self, region: str) -> bool:
        return bool(self.scene.object_state(region).is_open())

    def _finger_axis_local(self) -> np.ndarray:
        """The fingers' closing axis in the grip site's frame (measured, so no gripper model is assumed)."""
        sim = self.scene.sim
        left = np.array(sim.data.body_xpos[sim.model.body_name2id("gripper0_leftfinger")])
        right = np.array(sim.data.body_xpos[sim.model.body_name2id("gripper0_rightfinger")])
        d = left - right
        return self.scene.eef_rot().T @ (d / (np.linalg.norm(d) + 1e-9))

    # --- control ---------------------------------------------------------------------------------
    def _move(self, goal: np.ndarray, gripper: float, closing, tol: float | None = None):
        """Step toward `goal` until within `tol`, or until the hand stalls (blocked by contact or reach)."""
        tol = self.config.tol if tol is None else tol
        errors: list[float] = []
        for _ in range(self.config.waypoint_steps):
            err = float(np.linalg.norm(goal - self.scene.eef_pos()))
            if err < tol:
                return
            errors.append(err)
            if len(errors) > STALL_STEPS and errors[-STALL_STEPS - 1] - err < 0.002:
                return
            yield self._toward(goal, gripper, closing)

    def _toward(self, goal: np.ndarray, gripper: float, closing) -> np.ndarray:
        """One action that moves the grip site toward `goal`, pointing down, fingers closing along `closing`."""
        return self._action(goal, self._rot_error(closing), gripper)

    def _action(self, goal: np.ndarray, rot_error: np.ndarray, gripper: float) -> np.ndarray:
        """One OSC_POSE action: the grip site toward `goal`, the hand turned by `rot_error` (world axis-angle)."""
        cfg = self.config
        dpos = np.clip(cfg.pos_gain * (goal - self.scene.eef_pos()) / POS_SCALE, -cfg.max_speed, cfg.max_speed)
        drot = np.clip(cfg.rot_gain * rot_error / ROT_SCALE, -1.0, 1.0)
        return np.r_[dpos, drot, gripper]

    def _hold(self, gripper: float) -> np.ndarray:
        return np.r_[np.zeros(3), np.clip(self._rot_error(None) / ROT_SCALE, -1, 1), gripper]

    def _rot_error(self, closing) -> np.ndarray:
        """World-frame axis-angle from the current hand rotation to the desired one.

        The fingers are symmetric, so `closing` and its opposite are the same grasp: the nearer is taken."""
        rot = self.scene.eef_rot()
        current = rot @ self._closing_local
        current_h = current[:2] / (np.linalg.norm(current[:2]) + 1e-9)
        want = current_h if closing is None else np.asarray(closing, dtype=float)
        if float(np.dot(want, current_h)) < 0:
            want = -want
        desired = hand_rotation(self._closing_local, np.r_[want, 0.0], DOWN)
        return axis_angle(desired @ rot.T)


def _is_drawer_region(name: str) -> bool:
    """A cabinet's drawer interior (`..._top_region`), not its top surface (`..._top_side`)."""
    parts = name.rsplit("_", 2)
    return "cabinet" in name and parts[-1] == "region" and parts[-2] in ("top", "middle", "bottom")


def _is_table_region(name: str) -> bool:
    """A region site drawn on the table (`main_table_stove_front_region`), where a pushed object can go."""
    return name.endswith("_region") and "table" in name.split("_")[:2]
