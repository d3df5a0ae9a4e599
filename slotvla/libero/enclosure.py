"""Put an object into a region behind a hinged door's opening (a microwave's heating region).

The hand holds objects from above, and above the region is the enclosure's ceiling, so the hand never
goes in. The object is held by its handle, which must already face out of the opening (`handle_faces_out`,
checked before the grasp). The hand carries it to in front of the opening, passing above the open door's
top (a door swung open less than fully leans into the hand's way), lowers it to just above the floor and
moves it straight in until the hand's front edge reaches the opening's plane, then lets go: the object
now stands on the floor with its far part inside. The closed fingertips then push its handle until the
whole object is behind the plane, the hand pointing into the opening and tilted down (as
`articulated.close_drawer` pushes a drawer), which keeps the hand's back under the opening's top edge.
The door is shut afterwards by the plan's own `Close` step (`articulated.close_door`).

Geometry, read from the live scene (`Scene`) by casting rays: the opening's plane is the inner face of
the door as it stands when shut (`Scene.joint_at`), `inward` its normal toward the region, and the floor
the surface under the region's middle; `free_stretch` is the part of the opening that level rays pass
through at the carried object's heights.

Nothing here raises once an episode runs: a skill that cannot go on returns False and says why in the
expert's `phase`. What no state can change is raised at plan time (`check_region`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from slotvla.libero.articulated import CLOSE_PITCH, FINGERTIP_BELOW_SITE, Door, nearer_closing, slow
from slotvla.libero.goals import PickPlace, UnsupportedTask
from slotvla.libero.motion import CLOSE, HAND_ABOVE_SITE, HAND_HALF_LENGTH, HAND_HALF_WIDTH, HAND_HEIGHT, OPEN, stalled

HAND_MARGIN = 0.008  # m: the hand stays this far in front of the opening's plane while it holds the object
DOOR_CLEARANCE = 0.015  # m: the hand passes this far above the top of the open door on its way
FLOOR_CLEARANCE = 0.012  # m: the carried object's bottom passes this far above the enclosure's floor
INSIDE_MARGIN = 0.008  # m: the push ends once the object's nearest point is this far behind the plane
INSERT_LEAD = 0.03  # m: each push step aims this far past the fingertips
INSERT_SPEED = 0.4  # of full speed: the object slides instead of tipping
PUSH_HEIGHT = 0.5  # the fingertips push at this fraction of the handle's height above the floor
OPENING_SEARCH, OPENING_STEP = 0.2, 0.01  # m: rays across the opening, this far either side of the region
OPENING_PROBE, OPENING_DEPTH = 0.05, 0.1  # m: from in front of the plane; free if nothing this deep in
RAY_REACH = 0.4  # m: a ray from the region's middle that meets nothing this far has left the enclosure
MIN_DOOR_OPEN = 0.5  # rad the door must stand open for anything to go in
FACING_COS = 0.9  # the handle faces out if its direction is within about 25 degrees of -inward


@dataclass(frozen=True)
class Opening:
    """The front of an enclosure: `inward` (2,) points through the opening, horizontally; a point p is
    behind the opening's plane by dot(p, inward) - plane; `floor` is the height of the floor inside."""

    inward: np.ndarray
    plane: float
    floor: float

    @property
    def across_dir(self) -> np.ndarray:
        """(2,) the horizontal direction along the opening's plane; positions along it are dot(p, across_dir)."""
        return np.array([-self.inward[1], self.inward[0]])

    def point(self, depth: float, across: float) -> np.ndarray:
        """(2,) xy `depth` behind the plane (negative: in front of it), at `across` along it."""
        return self.inward * (self.plane + depth) + self.across_dir * across

    def depth(self, xy: np.ndarray) -> float:
        return float(np.dot(xy, self.inward)) - self.plane


def region_owner(scene, region: str) -> str | None:
    """The fixture a region site belongs to (`microwave_1` for `microwave_1_heating_region`), or None."""
    site = scene.env.object_sites_dict.get(region)
    return getattr(site, "parent_name", None) or None


def check_region(scene, region: str) -> None:
    """Raise UnsupportedTask unless the door in front of `region` can open; what the rays find
    (`opening_of`) depends on where the episode's state puts the fixture, so it is looked at then."""
    door = Door.of(scene, region_owner(scene, region))
    if door.shut_qpos - door.open_qpos < MIN_DOOR_OPEN:
        raise UnsupportedTask(f"the door of {region!r} opens {door.shut_qpos - door.open_qpos:.2f} rad only")


def opening_of(scene, region: str, door: Door, obj: str) -> Opening:
    """The opening in front of `region` (a site of the fixture that owns `door`), found by casting rays
    from the region's middle, level: those that leave the enclosure with its door swung fully open meet
    the door's inner face with the door shut, and that face is the opening's plane (`inward` its normal,
    toward the region); the floor is what a ray down from the middle meets. UnsupportedTask if the
    enclosure has no floor or no such face."""
    center = scene.site_pos(region)
    half = scene.site_size(region)
    floor = scene.surface_top([center[:2]], float(center[2]), float(center[2] - half[2]) - 0.05, exclude=obj)
    if floor is None:
        raise UnsupportedTask(f"{region!r} has no floor under its middle for {obj!r} to stand on")
    origin = np.r_[center[:2], float(floor) + 0.03]
    rays = [np.r_[np.cos(a), np.sin(a), 0.0] * RAY_REACH for a in np.deg2rad(np.arange(0.0, 360.0, 2.0))]
    with scene.joint_at(door.joint, door.open_qpos):
        out = [r for r in rays if scene.first_hit(origin, origin + r, exclude=obj) is None]
    with scene.joint_at(door.joint, door.shut_qpos):
        hits = [(r, scene.first_hit(origin, origin + r, exclude=obj)) for r in out]
    face = np.array([(origin + r * h)[:2] for r, h in hits if h is not None])  # points on the door's inner face
    if len(face) < 3:
        raise UnsupportedTask(f"no opening in front of {region!r}: its door, open or shut, changes no ray")
    # the face is flat: its normal is the direction the points spread least along
    _, _, vt = np.linalg.svd(face - face.mean(axis=0))
    inward = vt[-1] if np.dot(center[:2] - face.mean(axis=0), vt[-1]) > 0 else -vt[-1]
    return Opening(inward=inward, plane=float(np.mean(face @ inward)), floor=float(floor))


def free_stretch(scene, region: str, opening: Opening, door: Door, heights, obj: str) -> tuple[float, float] | None:
    """The widest stretch of the opening (as positions along it) that level rays pass through at every one
    of `heights`, the door swung fully open (the door as it stands is the hand's concern: `hand_across`):
    rays cast along `inward` from OPENING_PROBE in front of the plane, OPENING_STEP apart, are free where
    they meet nothing nearer than OPENING_DEPTH behind it (the back wall). The region's middle need not be
    the opening's: a microwave's control panel stands beside its opening. None if no ray passes."""
    c = float(np.dot(scene.site_pos(region)[:2], opening.across_dir))
    offsets = np.arange(-OPENING_SEARCH, OPENING_SEARCH + 1e-9, OPENING_STEP)
    ray = np.r_[opening.inward, 0.0] * (OPENING_PROBE + OPENING_DEPTH)
    with scene.joint_at(door.joint, door.open_qpos):
        free = [
            all(scene.first_hit(start, start + ray, exclude=obj) is None
                for start in (np.r_[opening.point(-OPENING_PROBE, c + off), z] for z in heights))
            for off in offsets
        ]  # fmt: skip
    runs, run = [], []
    for off, ok in zip(offsets, free, strict=True):
        if ok:
            run.append(off)
        elif run:
            runs.append(run)
            run = []
    if run:
        runs.append(run)
    if not runs:
        return None
    widest = max(runs, key=len)
    return c + widest[0], c + widest[-1]


def why_not_through(scene, step: PickPlace, handle_geom: int) -> str | None:
    """Why `step.obj` cannot be put through the opening in front of `step.target` as the scene stands, or
    None: no opening found, or its handle not pointing out of it (the hand holds it there and stays in
    front; nothing turns the object round)."""
    door = Door.of(scene, region_owner(scene, step.target))
    try:
        opening = opening_of(scene, step.target, door, step.obj)
    except UnsupportedTask as exc:
        return str(exc)
    out = scene.geom_box(np.array([handle_geom])).center[:2] - scene.body_pos(step.obj)[:2]
    if float(np.dot(out, -opening.inward)) <= FACING_COS * float(np.linalg.norm(out)):
        return f"the handle of {step.obj!r} does not face out of the opening in front of {step.target!r}"
    return None


def put_through_opening(expert, step: PickPlace, handle_geom: int) -> Iterator[np.ndarray]:
    """Carry the object `step.obj`, held by its handle (the hand already closed on it and lifted), into
    `step.target` behind a door and push it in until its nearest point is INSIDE_MARGIN behind the
    opening's plane; returns whether it got there. Where it cannot go in, the object is set back down."""
    sc, cfg = expert.scene, expert.config
    door = Door.of(sc, region_owner(sc, step.target))
    opening = opening_of(sc, step.target, door, step.obj)  # found before the grasp (why_not_through)
    expert.phase = f"place {step.obj} in {step.target}"
    closing = opening.across_dir  # fingers either side of the handle: the object hangs on the hand's inward side
    below = sc.eef_pos()[2] - sc.box(step.obj).lo[2]  # the hand's height above the held object's bottom
    # just above the floor: the lower the object goes in, the more room its top has under the ceiling
    carry_z = opening.floor + FLOOR_CLEARANCE + below
    # over to the opening with the hand above the door's top: a door not swung fully open leans into its way
    transit_z = max(carry_z + 0.05, door.top - HAND_ABOVE_SITE + DOOR_CLEARANCE)
    yield from expert.hand.move(np.r_[sc.eef_pos()[:2], transit_z], CLOSE, closing, tol=0.02)  # turned here
    reach = float(np.linalg.norm(sc.body_pos(step.obj)[:2] - sc.eef_pos()[:2]))
    hand_depth = -(HAND_HALF_WIDTH + HAND_MARGIN)  # the grip site's depth once the hand's front edge is at the plane
    far = depth_span(sc, step.obj, opening)[1] - opening.depth(sc.eef_pos()[:2])  # the object ahead of the hand
    outside = -(far + 0.02)  # the grip's depth with the whole object in front of the plane
    top = float(sc.box(step.obj).hi[2]) - float(sc.box(step.obj).lo[2])
    heights = [opening.floor + FLOOR_CLEARANCE + f * top for f in (0.05, 0.5, 0.95)]
    open_enough = door.shut_qpos - door.angle() >= MIN_DOOR_OPEN  # a second pass finds it shut by the first
    stretch = free_stretch(sc, step.target, opening, door, heights, step.obj) if open_enough else None
    across = None if stretch is None else hand_across(sc, step.obj, opening, stretch, (carry_z, transit_z),
                                                      (outside, hand_depth))  # fmt: skip
    if across is None:
        expert.phase = f"no way in front of {step.target} for {step.obj} and the hand"
        yield from _set_down(expert, step.obj)
        return False
    yield from expert.hand.move(np.r_[opening.point(outside, across), transit_z], CLOSE, closing, tol=0.015)
    if not _held(sc, step.obj, reach):
        return False
    yield from expert.hand.move(np.r_[opening.point(outside, across), carry_z], CLOSE, closing, tol=0.01)
    # level, so that the object's bottom clears the floor's front edge and its top the opening's
    yield from expert.hand.move(np.r_[opening.point(hand_depth, across), carry_z], CLOSE, closing, tol=0.006)
    if not _held(sc, step.obj, reach):
        return False
    release = opening.floor + cfg.release_height / 2
    errors: list[float] = []
    for _ in range(cfg.waypoint_steps):
        if sc.box(step.obj).lo[2] <= release:
            break
        goal = np.r_[opening.point(hand_depth, across), release + below - 0.01]
        errors.append(float(np.linalg.norm(goal - sc.eef_pos())))
        if stalled(errors):
            break
        yield expert.hand.toward(goal, CLOSE, closing)
    for _ in range(cfg.open_steps):
        yield expert.hand.hold(OPEN)
    # back and up before tilting: the tilted hand sweeps down in front of where the open fingers were
    yield from expert.hand.move(
        np.r_[opening.point(hand_depth - 0.03, across), sc.eef_pos()[2] + 0.06], OPEN, closing, tol=0.02
    )
    return (yield from push_in(expert, step.obj, opening, handle_geom, across))


def depth_span(scene, obj: str, opening: Opening) -> tuple[float, float]:
    """How far behind the opening's plane the nearest and the farthest points of `obj`'s box are."""
    box = scene.box(obj)
    corners = box.corners_xy
    depths = corners @ opening.inward - opening.plane
    return float(depths.min()), float(depths.max())


def hand_across(
    scene, obj: str, opening: Opening, stretch: tuple[float, float], heights: tuple[float, float],
    depths: tuple[float, float],
) -> float | None:  # fmt: skip
    """Where along the opening the held `obj` goes in (the grip site's position along it): the object
    within the free `stretch` and the whole hand, with its grip site from depth depths[0] to depths[1] and
    from height heights[0] to heights[1], clear of what stands in front of the plane (a door not swung
    fully open, the panel beside the opening); the place nearest the stretch's middle, or None."""
    box = scene.box(obj)
    corners = box.corners_xy
    grip = float(np.dot(scene.eef_pos()[:2], opening.across_dir))
    rel = corners @ opening.across_dir - grip  # the object's extent along the opening, about the grip
    lo, hi = stretch[0] - rel.min(), stretch[1] - rel.max()
    if lo > hi:
        return None
    middle = (lo + hi) / 2
    candidates = sorted(np.arange(lo, hi + 1e-9, 0.01), key=lambda a: abs(a - middle))
    along = np.linspace(-HAND_HALF_LENGTH, HAND_HALF_LENGTH, 21)
    ways = np.linspace(depths[0] - HAND_HALF_WIDTH, depths[1] + HAND_HALF_WIDTH, 8)
    for a in candidates:
        footprint = [opening.point(d, a + t) for d in ways for t in along]
        if scene.column_free(footprint, heights[1] + HAND_HEIGHT, heights[0] + HAND_ABOVE_SITE, exclude=obj):
            return float(a)
    return None


def push_in(expert, obj: str, opening: Opening, handle_geom: int, across: float) -> Iterator[np.ndarray]:
    """Push `obj` through the opening with the closed fingertips on its handle until its nearest point is
    INSIDE_MARGIN behind the plane; returns whether it got there. The hand stays at `across`, where it set
    the object down (checked clear by `hand_across`), even if the object turns a little as it slides: the
    opening is hardly wider than the hand, which following the object would run into its side."""
    sc, cfg = expert.scene, expert.config
    expert.phase = f"push {obj} in"
    approach = np.r_[opening.inward, 0.0] * np.cos(CLOSE_PITCH) + np.r_[0.0, 0.0, -1.0] * np.sin(CLOSE_PITCH)
    closing = nearer_closing(expert.hand, approach, np.r_[opening.across_dir, 0.0])  # the wrist mid-range
    site_from_tip = -approach * FINGERTIP_BELOW_SITE

    def contact() -> np.ndarray:  # (3,) the handle's outer face at the pushing height, as the object is now
        handle = sc.geom_box(np.array([handle_geom]))
        z = opening.floor + PUSH_HEIGHT * (float(handle.hi[2]) - opening.floor)
        return np.r_[opening.point(depth_span(sc, obj, opening)[0], across), z]

    start = contact() + site_from_tip - np.r_[opening.inward, 0.0] * 0.04
    # Tilt the hand where it is first, then go over: turning while the arm reaches out can stretch the
    # elbow straight, where the arm stalls short of the handle (seen in the sim).
    yield from expert.hand.move_pose(sc.eef_pos(), approach, closing, tol=0.03, rot_tol=0.15)
    yield from expert.hand.move_pose(np.r_[start[:2], sc.eef_pos()[2]], approach, closing, tol=0.03, rot_tol=0.3)
    yield from expert.hand.move_pose(start, approach, closing, tol=0.01, rot_tol=0.15)
    pushed: list[float] = []
    for _ in range(cfg.waypoint_steps * 2):
        near = depth_span(sc, obj, opening)[0]
        pushed.append(near)
        if near >= INSIDE_MARGIN:
            break
        if len(pushed) > 30 and pushed[-1] - pushed[-31] < 0.003:  # blocked
            break
        aim = contact() + site_from_tip + np.r_[opening.inward, 0.0] * INSERT_LEAD
        yield slow(expert.hand.toward_pose(aim, approach, closing), INSERT_SPEED)
    # straight back out, still tilted: turned in the opening, the hand's back would meet its top edge
    back = sc.eef_pos() - np.r_[opening.inward, 0.0] * 0.1
    yield from expert.hand.move_pose(back, approach, closing, tol=0.02, rot_tol=0.3)
    return depth_span(sc, obj, opening)[0] >= INSIDE_MARGIN


def _set_down(expert, obj: str) -> Iterator[np.ndarray]:
    """Lower the held object back to where the grasp lifted it from, let go and rise."""
    sc, cfg = expert.scene, expert.config
    floor = sc.surface_top([sc.body_pos(obj)[:2]], float(sc.box(obj).lo[2]), float(sc.box(obj).lo[2]) - 0.2, obj)
    drop = 0.0 if floor is None else max(0.0, float(sc.box(obj).lo[2]) - floor - cfg.release_height)
    yield from expert.hand.move(sc.eef_pos() - np.r_[0.0, 0.0, drop], CLOSE, None, tol=0.01)
    for _ in range(cfg.open_steps):
        yield expert.hand.hold(OPEN)
    yield from expert.hand.move(sc.eef_pos() + np.r_[0.0, 0.0, 0.08], OPEN, None, tol=0.02)


def _held(scene, obj: str, reach: float) -> bool:
    """Whether the object still hangs where it was grasped (its middle as far from the hand as then)."""
    return abs(float(np.linalg.norm(scene.body_pos(obj)[:2] - scene.eef_pos()[:2])) - reach) < 0.03
