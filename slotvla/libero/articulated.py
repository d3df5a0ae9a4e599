"""Scripted skills that move things without grasping them: drag a dish across the table, push a knob
round, slide a bowl out from under a drawer, hook a drawer open.

Each skill is a generator over the hand's motions (`motion.Hand`: `move`, `toward`, and `move_pose` for
a tilted hand), like the pick-and-place skills of `expert.py`, and watches the live state every
step (the object's position, the joint's angle) rather than replaying a fixed path. A skill is handed
the `ScriptedExpert` that runs it and uses its public `scene`, `config`, `hand` and `phase`. The geometry
helpers (`region_goal`, `inside_region`, `knob_contact`, `rotate2`) are pure numpy.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from slotvla.libero.goals import PickPlace, TurnOn, UnsupportedTask
from slotvla.libero.motion import CLOSE, Hand
from slotvla.libero.rotations import DOWN, axis_angle, hand_rotation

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
    beside the plate does not leave; so the closed fingertips go *into* the dish, onto the middle of its
    floor, press down and move toward the goal: friction drags the dish along (the hand presses harder
    than the dish's own weight holds it to the table). Pressing near the rim instead tips the dish over
    its far edge (seen in the sim).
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
    yield from expert.hand.move(np.r_[sc.eef_pos()[:2], above], CLOSE, u, tol=0.03)
    yield from expert.hand.move(np.r_[obj, above], CLOSE, u)
    yield from expert.hand.move(np.r_[obj, z + 0.01], CLOSE, u, tol=0.006)
    for _ in range(cfg.waypoint_steps * 2):
        obj = sc.body_pos(step.obj)[:2]
        if inside_region(obj, center, half, inset=PUSH_DONE_INSET):
            break
        u = _unit(goal - obj)
        aim = sc.eef_pos()[:2] + u * PUSH_LEAD
        yield slow(expert.hand.toward(np.r_[aim, z], CLOSE, u), PUSH_SPEED)
    yield from expert.hand.move(sc.eef_pos() + np.r_[0, 0, 0.06], CLOSE, None, tol=0.02)


def turn_on_knob(expert, step: TurnOn) -> Iterator[np.ndarray]:
    """Turn a fixture's hinge knob past its `turnon` threshold by pushing the side of its handle.

    The closed fingertips stay above the dial's tick marks and push the handle's part farthest from the
    axis (most torque) along the tangent; each step they aim at the contact point turned a little ahead
    of the joint's angle, so they follow the handle round.
    """
    sc = expert.scene
    expert.phase = f"turn on {step.fixture}"
    knob = Knob.of(sc, step.fixture)
    yield from expert.hand.move(np.r_[sc.eef_pos()[:2], max(knob.top + 0.08, sc.eef_pos()[2])], CLOSE, None, tol=0.03)
    start = knob.contact_point(0.0)
    yield from expert.hand.move(np.r_[start, knob.top + 0.05], CLOSE, knob.radial_dir(0.0))
    yield from expert.hand.move(np.r_[start, knob.push_z], CLOSE, knob.radial_dir(0.0), tol=0.006)
    q0 = knob.angle()
    for _ in range(expert.config.waypoint_steps * 2):
        turned = knob.angle() - q0
        if knob.angle() >= knob.on_at + KNOB_MARGIN:
            break
        aim = knob.contact_point(turned + KNOB_LEAD)
        yield expert.hand.toward(np.r_[aim, knob.push_z], CLOSE, knob.radial_dir(turned + KNOB_LEAD))
    yield from expert.hand.move(sc.eef_pos() + np.r_[0, 0, 0.06], CLOSE, None, tol=0.02)


class Knob:
    """A fixture's one-dof hinge knob: its axis, its handle, and where a fingertip pushes it round."""

    def __init__(self, scene, joint: str, on_at: float, push_radius: float = 0.035):
        import mujoco

        self.scene, self.joint, self.on_at = scene, joint, on_at
        model, data = scene.mj_model, scene.sim.data
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        body = int(model.jnt_bodyid[j])
        rot = np.asarray(data.xmat[body]).reshape(3, 3)
        self.axis = rot @ np.asarray(model.jnt_axis[j])  # (3,) world, +angle turns it on
        self.anchor = np.array(data.xanchor[j])  # (3,)
        if abs(self.axis[2]) < 0.9:
            raise UnsupportedTask(f"knob joint {joint!r} is not vertical (axis {self.axis.round(2)})")
        geoms = np.flatnonzero(np.asarray(model.geom_bodyid) == body)
        geoms = geoms[np.asarray(model.geom_contype)[geoms] != 0]
        boxes = [scene.geom_box(np.array([g])) for g in geoms]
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


def slow(action: np.ndarray, speed: float) -> np.ndarray:
    """The action with its translation clipped to `speed` of full scale."""
    out = action.copy()
    out[:3] = np.clip(out[:3], -speed, speed)
    return out


# --- clearing the way ------------------------------------------------------------------------------
NUDGE_SHIFTS = (0.03, 0.05, 0.07)  # m, the shortest that frees a grasp is used
NUDGE_DEPTH = 0.02  # the fingertips go this far below a bowl's rim to push its inside wall
LIFT_CLEARANCE = 0.25  # m above a bowl that must be free for it to be lifted out (a drawer overhangs)
LIFT_SLIDES = (0.01, 0.02, 0.03, 0.04)  # m, a grasped object is slid the shortest that frees its lift
LIFT_SLIDE_BAND = 0.05  # m above a rim: something whose top is this close over it is slid out from under


def nudge_shift(expert, obj: str) -> np.ndarray | None:
    """(2,) the shortest slide of a bowl `obj` after which it can be grasped and lifted straight up (see
    `graspable_at`); zero if it can be already, None if no listed shift does it. The scene is read as it
    is now (see Scene.joint_at for planning against a drawer that is not open yet)."""
    center = expert.scene.box(obj).center[:2]
    if graspable_at(expert, obj, center):
        return np.zeros(2)
    return _shortest_shift(NUDGE_SHIFTS, center, lambda spot: graspable_at(expert, obj, spot))


def _shortest_shift(shifts, center: np.ndarray, ok) -> np.ndarray | None:
    """(2,) the first of `shifts` (shortest first), in any of 12 directions, that takes `center` to a
    spot where `ok(spot)`; None if none does."""
    for shift in shifts:
        for k in range(12):
            d = np.array([np.cos(np.pi / 6 * k), np.sin(np.pi / 6 * k)])
            if ok(center + d * shift):
                return d * shift
    return None


def _ring(box, spot: np.ndarray) -> list[np.ndarray]:
    """12 points round an object's footprint at `spot`, on a circle a tenth wider than its narrower side."""
    radius = float(min(box.size[0], box.size[1]) / 2) * 1.1
    return [spot + np.array([np.cos(a), np.sin(a)]) * radius for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]


def graspable_at(expert, obj: str, spot: np.ndarray) -> bool:
    """Whether the bowl `obj`, standing at `spot`, would have nothing else on or over it up to the height
    it is carried at, and a rim grasp whose whole hand has a free way down."""
    box = expert.scene.box(obj)
    return liftable_at(expert, obj, spot) and bool(expert.hand.rim_sides(obj, box, spot)[1])


def liftable_at(expert, obj: str, spot: np.ndarray) -> bool:
    """Whether nothing else stands on, over or round the object `obj` (a ring a tenth wider than it) from
    the height it is carried at down to a centimetre above its floor, were it at `spot`."""
    sc = expert.scene
    box = sc.box(obj)
    return sc.column_free([spot, *_ring(box, spot)], float(box.hi[2]) + LIFT_CLEARANCE, float(box.lo[2]) + 0.01, obj)


def lift_slide(expert, obj: str) -> np.ndarray:
    """(2,) the shortest slide (LIFT_SLIDES) after which nothing overhangs the object `obj`: zero if
    nothing round its rim has its top within LIFT_SLIDE_BAND above the rim (or no listed slide frees it),
    else a shift to a spot free all the way down to its floor.

    A bowl at the back of libero_spatial's top drawer stands with its rim 2 mm in front of the cabinet's
    top panel, whose top is 1.3 cm above the rim; lifted there by one side of its rim it tilts, catches
    under the panel and slips out of the fingers (seen in the sim), so the grasping hand first slides it
    forward along the drawer's floor. Higher things are left alone: a bowl that stands under an open
    drawer's floor, 11 cm up, lifts clear, and a slide loosens the grasp (seen in the sim)."""
    sc = expert.scene
    box = sc.box(obj)
    center = box.center[:2]
    rim = float(box.hi[2])
    tops = [sc.surface_top([p], rim + LIFT_CLEARANCE, rim, obj) for p in _ring(box, center)]
    if not any(t is not None and t < rim + LIFT_SLIDE_BAND for t in tops):
        return np.zeros(2)
    shift = _shortest_shift(LIFT_SLIDES, center, lambda spot: liftable_at(expert, obj, spot))
    return np.zeros(2) if shift is None else shift


def nudge(expert, obj: str, shift: np.ndarray) -> Iterator[np.ndarray]:
    """Slide a bowl by `shift` (2,) with the closed fingertips pushing its inside wall, just below the rim
    (low enough to slide it, not tip it: the wall is pushed 3 cm up, the bowl is 11 cm across)."""
    sc, cfg = expert.scene, expert.config
    expert.phase = f"nudge {obj}"
    box = sc.box(obj)
    start = box.center[:2]
    d, dist = _unit(shift), float(np.linalg.norm(shift))
    across = _perpendicular(d)  # the closed fingers' narrow side (2.4 cm) faces the wall
    z = float(box.hi[2]) - NUDGE_DEPTH + FINGERTIP_BELOW_SITE
    inner = float(min(box.size[0], box.size[1]) / 2) - 0.006 - 0.012  # wall thickness, half a finger
    yield from expert.hand.move(np.r_[sc.eef_pos()[:2], max(float(box.hi[2]) + cfg.approach_height, sc.eef_pos()[2])],
                            CLOSE, across, tol=0.03)
    yield from expert.hand.move(np.r_[start, float(box.hi[2]) + cfg.approach_height], CLOSE, across)
    yield from expert.hand.move(np.r_[start, z], CLOSE, across, tol=0.006)
    for _ in range(cfg.waypoint_steps):
        if np.dot(sc.body_pos(obj)[:2] - start, d) >= dist:
            break
        aim = sc.eef_pos()[:2] + d * PUSH_LEAD
        if np.dot(sc.eef_pos()[:2] - start, d) > inner + dist + 0.01:  # the bowl stayed behind
            break
        yield slow(expert.hand.toward(np.r_[aim, z], CLOSE, across), PUSH_SPEED)
    # Back up and turn the hand back to its home rotation: the way the nudge turned it, not the other
    # (a skill that starts from a hand turned half round swings the arm about).
    home = expert.hand.home_rot @ expert.hand.closing_local
    yield from expert.hand.move_pose(np.r_[sc.eef_pos()[:2] - d * 0.02, float(box.hi[2]) + cfg.approach_height], DOWN,
                          home, tol=0.02, rot_tol=np.inf)  # the next skill finishes the turn on its way


def _perpendicular(v: np.ndarray) -> np.ndarray:
    v = _unit(v)
    return np.array([-v[1], v[0]])


# --- drawers ----------------------------------------------------------------------------------------
DRAWER_PITCH = np.deg2rad(25)  # the hand points into the cabinet and this far down, fingertips first
DRAWER_PULL_SPEED = 0.6  # of full speed: the drawer's slide is damped (50 N s/m)
DRAWER_TRIES = 2  # a hook that slips off the bar is laid on again from the front


def open_drawer(expert, step) -> Iterator[np.ndarray]:
    """Pull a drawer open with the closed fingertips hooked behind its handle bar, from the front.

    From above the fingers find no room behind a bar (the next drawer's handle or the cabinet's top
    overhangs it), so the hand points into the cabinet, tilted down, lays the fingertips over the bar's
    back edge, presses down and pulls along the slide axis until LIBERO's `Open` holds with a margin.
    """
    sc = expert.scene
    expert.phase = f"open {step.region}"
    drawer = Drawer.of(sc, step.region)
    o = drawer.opening
    approach = -o * np.cos(DRAWER_PITCH) + np.r_[0, 0, -1.0] * np.sin(DRAWER_PITCH)
    closing = nearer_closing(expert.hand, approach, np.r_[-o[1], o[0], 0.0])  # across the slide: along the bar
    site_from_tip = -approach * FINGERTIP_BELOW_SITE
    # Turn in two stages, about the vertical first and then down-forward about the closing axis: a
    # single turn of 150 degrees or more swings the arm about (seen after a nudge had turned the hand).
    lift = np.r_[sc.eef_pos()[:2], max(sc.eef_pos()[2], drawer.hook_point()[2] + 0.08)]
    expert.phase = f"open {step.region}: turn"
    yield from expert.hand.move_pose(lift, DOWN, closing, tol=0.03, rot_tol=0.6)
    for _ in range(DRAWER_TRIES):
        # Turn the hand in front of the bar, well clear of it, then lay the fingertips over its back edge.
        front = drawer.hook_point() + site_from_tip + o * 0.10 + np.r_[0, 0, 0.03]
        expert.phase = f"open {step.region}: hook"
        yield from expert.hand.move_pose(front + np.r_[0, 0, 0.03], approach, closing, tol=0.03, rot_tol=0.2)
        yield from expert.hand.move_pose(front, approach, closing, tol=0.02, rot_tol=0.1)
        yield from expert.hand.move_pose(drawer.hook_point() + site_from_tip + np.r_[0, 0, 0.01], approach, closing,
                              tol=0.006)
        opened: list[float] = []
        expert.phase = f"open {step.region}: pull"
        for _ in range(expert.config.waypoint_steps * 2):
            opened.append(drawer.opened())
            if opened[-1] >= drawer.open_at + 0.01:
                break
            if len(opened) > 20 and opened[-1] - opened[-21] < 0.005:  # the fingertips are not pulling it
                break
            aim = drawer.hook_point() + site_from_tip + o * 0.03 + np.r_[0, 0, -0.012]
            yield slow(expert.hand.toward_pose(aim, approach, closing), DRAWER_PULL_SPEED)
        if drawer.opened() >= drawer.open_at + 0.01:
            break
        yield from expert.hand.move_pose(sc.eef_pos() + o * 0.04 + np.r_[0, 0, 0.03], approach, closing, tol=0.02)
    yield from expert.hand.move_pose(sc.eef_pos() + o * 0.03 + np.r_[0, 0, 0.06], approach, closing, tol=0.02)


class Drawer:
    """A drawer's slide joint: the opening direction, the handle bar, and how far it is open (m)."""

    def __init__(self, scene, joint: str, open_range: tuple[float, float]):
        import mujoco

        self.scene, self.joint = scene, joint
        model, data = scene.mj_model, scene.sim.data
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        self._body = int(model.jnt_bodyid[j])
        axis = np.asarray(data.xmat[self._body]).reshape(3, 3) @ np.asarray(model.jnt_axis[j])
        # LIBERO's open range lies on one side of zero; the drawer opens toward that sign along the axis.
        sign = np.sign(np.mean(open_range))
        opening = sign * axis
        self.opening = np.r_[opening[:2], 0.0] / (np.linalg.norm(opening[:2]) + 1e-9)  # (3,) horizontal
        self._sign = sign
        self.open_at = float(min(abs(open_range[0]), abs(open_range[1])))  # metres out to count as open
        self._q0 = self.scene.joint_qpos(joint)
        geoms = np.flatnonzero(np.asarray(model.geom_bodyid) == self._body)
        self._geoms = geoms = geoms[np.asarray(model.geom_contype)[geoms] != 0]
        boxes = [scene.geom_box(np.array([g])) for g in geoms]
        bar = max(boxes, key=lambda b: float(np.dot(b.center, self.opening)))  # the handle stands out most
        back = min(float(np.dot(c, self.opening)) for c in (bar.lo, bar.hi))
        lateral = bar.center - np.dot(bar.center, self.opening) * self.opening
        self._hook0 = np.r_[(lateral + self.opening * (back - 0.006))[:2], bar.hi[2]]  # over the bar's back edge
        front = max(float(np.dot(c, self.opening)) for c in (bar.lo, bar.hi))
        self._bar_front0 = np.r_[(lateral + self.opening * front)[:2], bar.center[2]]
        self._body0 = np.array(data.xpos[self._body])

    @classmethod
    def of(cls, scene, region: str) -> Drawer:
        """The drawer whose interior is the region site `region`, from LIBERO's site-object joints."""
        env = scene.env
        site = env.object_sites_dict.get(region)
        joints = list(getattr(site, "joints", None) or [])
        parent = env.get_object(getattr(site, "parent_name", "")) if site is not None else None
        ranges = None if parent is None else parent.object_properties.get("articulation", {}).get(
            "default_open_ranges")
        if len(joints) != 1 or ranges is None:
            raise UnsupportedTask(f"{region!r} has no single drawer joint with an open range")
        return cls(scene, joints[0], (float(ranges[0]), float(ranges[1])))

    @property
    def open_qpos(self) -> float:
        """The joint position the skill pulls the drawer to: LIBERO's `Open` with a centimetre to spare."""
        return float(self._sign * (self.open_at + 0.01))

    def opened(self) -> float:
        """How far the drawer has come out (m, >= 0 when pulled)."""
        return float(self._sign * self.scene.joint_qpos(self.joint))

    def top(self) -> float:
        """Height of the drawer's highest wall, as it is now (m)."""
        return float(self.scene.geom_box(self._geoms).hi[2])

    def bar_front(self) -> np.ndarray:
        """(3,) the middle of the handle bar's front face, as the drawer is now."""
        moved = np.array(self.scene.sim.data.xpos[self._body]) - self._body0
        return self._bar_front0 + moved

    def closed(self) -> bool:
        """LIBERO's `Close`: the joint at or past its closed end (zero), with a millimetre to spare."""
        return self._sign * self.scene.joint_qpos(self.joint) < -0.001

    def hook_point(self) -> np.ndarray:
        """(3,) where the fingertips go: just behind the bar's back edge at its top, as the drawer is now."""
        moved = np.array(self.scene.sim.data.xpos[self._body]) - self._body0
        return self._hook0 + moved


def nearer_closing(hand: Hand, approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """`closing` or its opposite, whichever hand rotation is nearer the hand's rotation at the start of the
    episode (the robot's home pose, wrist mid-range).

    The fingers are symmetric, but the two rotations are not: turning the hand from pointing down to
    pointing into a cabinet, the farther one runs the wrist into its joint limit (seen in the sim: 0/5
    drawers opened with it, 5/5 with the nearer). Chosen once per skill so the hand never flips midway."""
    home = hand.home_rot
    angles = [np.linalg.norm(axis_angle(hand_rotation(hand.closing_local, s * closing, approach) @ home.T))
              for s in (1.0, -1.0)]
    return closing if angles[0] <= angles[1] else -closing


# --- closing -----------------------------------------------------------------------------------------
CLOSE_PUSH_SPEED = 0.5  # of full speed, for a drawer's damped slide and a door's swing
CLOSE_LEAD = 0.03  # m: each step aims this far past the fingertips along the push
CLOSE_PITCH = np.deg2rad(40)  # the hand points into the cabinet and this far down to push a drawer shut
DOOR_LEAD = 0.3  # rad: the fingertips aim this far ahead of the door's current angle


def close_drawer(expert, drawer: Drawer) -> Iterator[np.ndarray]:
    """Push an open drawer shut with the closed fingertips on the front of its handle bar, along the slide
    axis, until LIBERO's `Close` holds (the joint past zero, at its stop).

    A hand pointing straight down runs its back into the cabinet's front (the next drawer's handle) 4 cm
    before the drawer is shut (seen in the sim), so, as for opening, the hand points into the cabinet,
    tilted CLOSE_PITCH down, fingertips first, and stays in front of and above the bar."""
    sc, cfg = expert.scene, expert.config
    expert.phase = f"close {drawer.joint}"
    o = drawer.opening
    approach = -o * np.cos(CLOSE_PITCH) + np.r_[0, 0, -1.0] * np.sin(CLOSE_PITCH)
    closing = nearer_closing(expert.hand, approach, np.r_[-o[1], o[0], 0.0])
    site_from_tip = -approach * FINGERTIP_BELOW_SITE
    lift = np.r_[sc.eef_pos()[:2], max(sc.eef_pos()[2], drawer.top() + 0.08)]
    yield from expert.hand.move_pose(lift, DOWN, closing, tol=0.03, rot_tol=0.6)
    front = drawer.bar_front() + site_from_tip + o * 0.08 + np.r_[0, 0, 0.03]
    # over the front first, at the lifted height: the straight way down crosses the drawer's front wall
    yield from expert.hand.move_pose(np.r_[front[:2], lift[2]], approach, closing, tol=0.03, rot_tol=0.3)
    # a staging point only: the arm can stall 5 cm above it, tilted that far out (seen in the sim)
    yield from expert.hand.move_pose(front, approach, closing, tol=0.07, rot_tol=0.15)
    yield from expert.hand.move_pose(drawer.bar_front() + site_from_tip + o * 0.01, approach, closing, tol=0.008)
    pushed: list[float] = []
    for _ in range(cfg.waypoint_steps * 2):
        pushed.append(drawer.opened())
        if drawer.closed():
            break
        if len(pushed) > 30 and pushed[-31] - pushed[-1] < 0.003:  # blocked
            break
        aim = drawer.bar_front() + site_from_tip - o * CLOSE_LEAD
        yield slow(expert.hand.toward_pose(aim, approach, closing), CLOSE_PUSH_SPEED)
    yield from expert.hand.move_pose(sc.eef_pos() + o * 0.05 + np.r_[0, 0, 0.04], approach, closing, tol=0.02)


def close_door(expert, door: Door) -> Iterator[np.ndarray]:
    """Swing a hinged door shut by pushing its outer face, near its free edge, round the hinge.

    Like the knob: the closed fingertips stand behind the door (on the side it must move away from) at
    its middle height and each step aim at the contact point turned a little ahead of the door's angle,
    so they follow the door round until LIBERO's `Close` holds."""
    sc, cfg = expert.scene, expert.config
    expert.phase = f"close {door.fixture}"
    radial = door.radial_dir(0.0)
    yield from expert.hand.move(np.r_[sc.eef_pos()[:2], max(sc.eef_pos()[2], door.top + 0.06)], CLOSE, radial,
                                tol=0.03)
    start = door.contact_point(0.0)
    yield from expert.hand.move(np.r_[start, door.top + 0.04], CLOSE, radial)
    yield from expert.hand.move(np.r_[start, door.push_z], CLOSE, radial, tol=0.01)
    q0 = door.angle()
    for _ in range(cfg.waypoint_steps * 2):
        if door.closed():
            break
        turned = door.angle() - q0
        aim = door.contact_point(turned + DOOR_LEAD)
        yield slow(expert.hand.toward(np.r_[aim, door.push_z], CLOSE, door.radial_dir(turned + DOOR_LEAD)),
                    CLOSE_PUSH_SPEED)
    yield from expert.hand.move(sc.eef_pos() + np.r_[0, 0, 0.06], CLOSE, None, tol=0.02)


class Door:
    """A fixture's hinged door (e.g. a microwave's): its vertical hinge, its free edge, how far it is shut."""

    def __init__(self, scene, fixture: str, joint: str, close_at: float):
        import mujoco

        self.scene, self.fixture, self.joint, self.close_at = scene, fixture, joint, close_at
        model, data = scene.mj_model, scene.sim.data
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        body = int(model.jnt_bodyid[j])
        self.axis = np.asarray(data.xmat[body]).reshape(3, 3) @ np.asarray(model.jnt_axis[j])
        if abs(self.axis[2]) < 0.9:
            raise UnsupportedTask(f"door joint {joint!r} of {fixture!r} is not vertical (axis {self.axis.round(2)})")
        self.anchor = np.array(data.xanchor[j])
        from slotvla.libero.scene import _subtree

        sub = _subtree(np.asarray(model.body_parentid), body)
        geoms = np.flatnonzero(np.isin(np.asarray(model.geom_bodyid), sub))
        # a microwave's door collides through conaffinity alone (contype 0)
        solid = (np.asarray(model.geom_contype)[geoms] != 0) | (np.asarray(model.geom_conaffinity)[geoms] != 0)
        if not solid.any():
            raise UnsupportedTask(f"door joint {joint!r} of {fixture!r} moves no solid geom")
        self.solid_geoms = geoms[solid]
        # the ends of its range, shut at the high one as `closed` has it (LIBERO's doors close toward 0)
        self.open_qpos, self.shut_qpos = (float(v) for v in model.jnt_range[j])
        box = scene.geom_box(self.solid_geoms)
        self.top = float(box.hi[2])
        self.push_z = float(box.lo[2] + box.hi[2]) / 2 + FINGERTIP_BELOW_SITE
        # The free edge: the door's farthest corner from the hinge, in the plane.
        corners = box.corners_xy
        radial = box.center[:2] - self.anchor[:2]
        self._radial0 = radial / (np.linalg.norm(radial) + 1e-9)
        reach = float(max(np.dot(c - self.anchor[:2], self._radial0) for c in corners))
        self._push_radius = 0.75 * reach
        self._q0 = self.angle()

    @classmethod
    def of(cls, scene, fixture: str) -> Door:
        """The door of `fixture`, its only hinge joint with a LIBERO close range."""
        env = scene.env
        try:
            obj = env.get_object(fixture)
        except Exception:  # LIBERO raises its own errors for unknown names
            obj = None
        ranges = None if obj is None else obj.object_properties.get("articulation", {}).get("default_close_ranges")
        joints = [j for j in getattr(obj, "joints", []) if j.startswith(fixture)]
        if ranges is None or len(joints) != 1:
            raise UnsupportedTask(f"{fixture!r} has neither a drawer region nor a single door joint with a close range")
        return cls(scene, fixture, joints[0], float(min(ranges)))

    def angle(self) -> float:
        return self.scene.joint_qpos(self.joint)

    def closed(self) -> bool:
        return self.angle() > self.close_at + 0.002

    def radial_dir(self, turned: float) -> np.ndarray:
        """(2,) unit vector from the hinge toward the free edge after turning by `turned` rad."""
        return rotate2(self._radial0, turned * np.sign(self.axis[2]))

    def contact_point(self, turned: float) -> np.ndarray:
        """(2,) grip-site xy behind the door's face, after the door turned by `turned` rad from the start."""
        return knob_contact(self.anchor[:2], self.radial_dir(turned), self._push_radius, 0.03, np.sign(self.axis[2]))
