"""Scripted skills that move things without grasping them: push an object across the table, turn a knob.

Each skill is a generator over the expert's control primitives (`_move`, `_toward`, `_hold`), like the
pick-and-place skills of `expert.py`, and watches the live state every step (the object's position, the
joint's angle) rather than replaying a fixed path. The geometry helpers at the bottom are pure numpy.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from slotvla.libero.goals import PickPlace, TurnOn, UnsupportedTask

CLOSE = 1.0
FINGERTIP_BELOW_SITE = 0.013  # the closed fingertips reach this far below the grip site (measured)
PUSH_PRESS = 0.008  # the fingertips aim this far below the dish's floor: the normal force friction needs
PUSH_LEAD = 0.02  # each step aims this far ahead of the fingertips
PUSH_INSET = 0.02  # the dish is aimed this far inside the region's edge ...
PUSH_DONE_INSET = 0.012  # ... and the push ends once it is this far inside
PUSH_SPEED = 0.4  # of the controller's full speed, so the dish slides instead of tipping
KNOB_LEAD = 0.25  # rad: the fingertip aims this far ahead of the knob's current angle
KNOB_MARGIN = 0.25  # rad past the predicate's threshold, so the knob does not spring back below it


# --- skills ------------------------------------------------------------------------------------------
def push_to_region(expert, step: PickPlace) -> Iterator[np.ndarray]:
    """Slide a dish (`step.obj`, too wide to grasp) along the table until its body is inside the region
    site `step.target`.

    Pushing from outside needs room behind the dish for the whole hand (20 cm across), which a cabinet
    beside the plate does not leave; so the closed fingertips go *into* the dish, on its floor on the
    middle, press down a little and move toward the goal: the pads' friction (2, the table's 1) drags
    it along. Pressing near the rim instead tips the dish over its far edge.
    """
    sc, cfg = expert.scene, expert.config
    expert.phase = f"push {step.obj} to {step.target}"
    center, half = sc.site_pos(step.target)[:2], sc.site_size(step.target)[:2]
    box = sc.box(step.obj)
    obj = sc.body_pos(step.obj)[:2]
    floor = _floor_height(sc, step.obj)
    if floor is None or box.hi[2] - floor < 0.005:
        raise UnsupportedTask(f"{step.obj!r} is too wide to grasp and has no dish floor to push it by")
    goal = region_goal(obj, center, half, inset=PUSH_INSET)
    z = floor + FINGERTIP_BELOW_SITE - PUSH_PRESS
    above = max(float(box.hi[2]) + cfg.approach_height, sc.eef_pos()[2])
    u = _unit(goal - obj)
    start = obj
    yield from expert._move(np.r_[sc.eef_pos()[:2], above], CLOSE, u, tol=0.03)
    yield from expert._move(np.r_[start, above], CLOSE, u)
    yield from expert._move(np.r_[start, z + 0.01], CLOSE, u, tol=0.006)
    for _ in range(cfg.waypoint_steps * 2):
        obj = sc.body_pos(step.obj)[:2]
        if inside_region(obj, center, half, inset=PUSH_DONE_INSET):
            break
        u = _unit(goal - obj)
        aim = sc.eef_pos()[:2] + u * PUSH_LEAD
        yield _slow(expert._toward(np.r_[aim, z], CLOSE, u), PUSH_SPEED)
    yield from expert._move(sc.eef_pos() + np.r_[0, 0, 0.06], CLOSE, None, tol=0.02)


def turn_on_knob(expert, step: TurnOn) -> Iterator[np.ndarray]:
    """Turn a fixture's hinge knob past its `turnon` threshold by pushing the side of its handle.

    The closed fingertips stay above the dial's tick marks and push the handle's part farthest from the
    axis (most torque) along the tangent; each step they aim at the contact point turned a little ahead
    of the joint's angle, so they follow the handle round.
    """
    sc = expert.scene
    expert.phase = f"turn on {step.fixture}"
    knob = Knob.of(sc, step.fixture)
    yield from expert._move(np.r_[sc.eef_pos()[:2], max(knob.top + 0.08, sc.eef_pos()[2])], CLOSE, None, tol=0.03)
    start = knob.contact_point(0.0)
    yield from expert._move(np.r_[start, knob.top + 0.05], CLOSE, knob.radial_dir(0.0))
    yield from expert._move(np.r_[start, knob.push_z], CLOSE, knob.radial_dir(0.0), tol=0.006)
    q0 = knob.angle()
    for _ in range(expert.config.waypoint_steps * 2):
        turned = knob.angle() - q0
        if knob.angle() >= knob.on_at + KNOB_MARGIN:
            break
        aim = knob.contact_point(turned + KNOB_LEAD)
        yield expert._toward(np.r_[aim, knob.push_z], CLOSE, knob.radial_dir(turned + KNOB_LEAD))
    yield from expert._move(sc.eef_pos() + np.r_[0, 0, 0.06], CLOSE, None, tol=0.02)


class Knob:
    """A fixture's one-dof hinge knob: its axis, its handle, and where a fingertip pushes it round."""

    def __init__(self, scene, joint: str, on_at: float, push_radius: float = 0.035):
        import mujoco

        self.scene, self.joint, self.on_at = scene, joint, on_at
        model, data = scene._model, scene.sim.data
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        body = int(model.jnt_bodyid[j])
        rot = np.asarray(data.xmat[body]).reshape(3, 3)
        self.axis = rot @ np.asarray(model.jnt_axis[j])  # (3,) world, +angle turns it on
        self.anchor = np.array(data.xanchor[j])  # (3,)
        if abs(self.axis[2]) < 0.9:
            raise UnsupportedTask(f"knob joint {joint!r} is not vertical (axis {self.axis.round(2)})")
        geoms = np.flatnonzero(np.asarray(model.geom_bodyid) == body)
        geoms = geoms[np.asarray(model.geom_contype)[geoms] != 0]
        boxes = [scene._box_of(np.array([g])) for g in geoms]
        self.top = max(float(b.hi[2]) for b in boxes)
        # The handle is what stands above the dial's flat tick marks; the fingertips push its far end.
        dial = min(float(b.hi[2]) for b in boxes)
        tall = [b for b in boxes if b.hi[2] > dial + 0.02]
        self.push_z = max(dial + FINGERTIP_BELOW_SITE + 0.008, self.top - 0.012)
        far = max(tall, key=lambda b: np.linalg.norm(b.center[:2] - self.anchor[:2]))
        radial = far.center[:2] - self.anchor[:2]
        self._radial0 = radial / (np.linalg.norm(radial) + 1e-9)  # (2,) toward the handle's far end
        self._half_width = float(min(far.size[0], far.size[1]) / 2)
        self._push_radius = min(push_radius, float(np.linalg.norm(radial)) + 0.01)
        self._q_start = self.angle()

    @classmethod
    def of(cls, scene, fixture: str) -> Knob:
        """The knob of `fixture`, found as its only hinge joint with a LIBERO `turnon` range."""
        env = scene.env
        obj = env.get_object(fixture)
        ranges = obj.object_properties.get("articulation", {}).get("default_turnon_ranges")
        joints = [j for j in getattr(obj, "joints", []) if j.startswith(fixture)]
        if ranges is None or len(joints) != 1:
            raise UnsupportedTask(f"{fixture!r} has no single knob joint with a turn-on range")
        return cls(scene, joints[0], float(min(ranges)))

    def angle(self) -> float:
        return self.scene.joint_qpos(self.joint)

    def radial_dir(self, turned: float) -> np.ndarray:
        """(2,) unit vector from the axis to the handle's far end after turning by `turned` rad."""
        return rotate2(self._radial0, turned * np.sign(self.axis[2]))

    def contact_point(self, turned: float) -> np.ndarray:
        """(2,) grip-site xy behind the handle (on the side it must move away from), after `turned` rad."""
        return knob_contact(self.anchor[:2], self.radial_dir(turned), self._push_radius,
                            self._half_width + 0.012, np.sign(self.axis[2]))


# --- pure geometry ----------------------------------------------------------------------------------
def region_goal(obj_xy: np.ndarray, center: np.ndarray, half: np.ndarray, inset: float) -> np.ndarray:
    """(2,) the point of the region (centre, half sizes; shrunk by `inset`) nearest to the object: the
    shortest push, which passes least of the table's other objects."""
    margin = np.maximum(np.asarray(half, float) - inset, 0.0)
    return np.clip(np.asarray(obj_xy, float), np.asarray(center) - margin, np.asarray(center) + margin)


def inside_region(xy: np.ndarray, center: np.ndarray, half: np.ndarray, inset: float = 0.0) -> bool:
    """Whether `xy` lies in the region's rectangle shrunk by `inset` on every side."""
    return bool(np.all(np.abs(np.asarray(xy, float) - center) < np.asarray(half, float) - inset))


def knob_contact(anchor_xy, radial: np.ndarray, radius: float, offset: float, turn_sign: float) -> np.ndarray:
    """(2,) a point at `radius` along `radial` from the axis, `offset` behind the handle, where "behind" is
    opposite to the direction that point moves when the knob turns by +`turn_sign`."""
    r = np.asarray(radial, float)
    tangent = turn_sign * np.array([-r[1], r[0]])  # z x radial: the motion of a point turning +z
    return np.asarray(anchor_xy, float) + r * radius - tangent * offset


def rotate2(v: np.ndarray, angle: float) -> np.ndarray:
    """(2,) `v` turned counter-clockwise by `angle` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float)
    return v / (np.linalg.norm(v) + 1e-9)


def _floor_height(scene, obj: str) -> float | None:
    """Height of the object's surface at its body's xy (a dish's floor), by a ray cast from above."""
    xy, top = scene.body_pos(obj)[:2], float(scene.box(obj).hi[2])
    start, end = np.r_[xy, top + 0.05], np.r_[xy, top - 0.1]
    hit = scene.first_hit(start, end)
    return None if hit is None else float(start[2] + (end[2] - start[2]) * hit)


def _slow(action: np.ndarray, speed: float) -> np.ndarray:
    """The action with its translation clipped to `speed` of full scale."""
    out = action.copy()
    out[:3] = np.clip(out[:3], -speed, speed)
    return out
