"""A scripted LIBERO expert that reads the simulator's privileged state (numpy only, no rendering).

It solves pick-and-place goals (`on`/`in`), opens drawers, turns on stoves and pushes a dish too wide
to grasp into a table region, through the env's own OSC_POSE controller, so its actions are the same
7-D deltas a learned policy emits. Each skill is a generator that looks at the live scene every step
and yields one action, which keeps the closed loop (objects slip, the arm lags the set point) in one
readable place. Grasping skills are here; those that move things without a grasp (hook a drawer, push
a knob round, slide a dish or a bowl) are in `articulated.py`, and putting a handled object behind a
hinged door's opening (a mug into a microwave) in `enclosure.py`; all drive the hand through `motion.Hand`.

Contract (docs/dev/CONTRACTS.md):

    expert = ScriptedExpert.for_task(task_spec, env)   # raises UnsupportedTask
    expert.reset(obs)                                  # after the initial state is set
    action = expert.act(obs)                           # (7,) float64 in env units
    expert.cameras                                     # ()
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from slotvla.libero.articulated import (
    Door,
    Drawer,
    Knob,
    close_door,
    close_drawer,
    lift_slide,
    nudge,
    nudge_shift,
    open_drawer,
    push_to_region,
    turn_on_knob,
)
from slotvla.libero.enclosure import check_region, put_through_opening, region_owner, why_not_through
from slotvla.libero.goals import (
    Close,
    OpenDrawer,
    PickPlace,
    Step,
    TurnOn,
    UnsupportedTask,
    plan_from_goal,
    step_predicate,
)
from slotvla.libero.motion import CLOSE, OPEN, ExpertConfig, Hand, stalled
from slotvla.libero.scene import Scene

__all__ = ["ExpertConfig", "ScriptedExpert", "UnsupportedTask"]

MAX_GRASP_WIDTH = 0.075  # the Panda's fingers open to about 8 cm
HANDLE_BAND = 0.035  # a handle's top is within this of its object's top (m)
DRAWER_PLACE_INSET = 0.045  # m: an object put in a drawer goes this far inside the region's front edge
SPREAD = 0.1  # m between the bodies of objects put side by side on one region
HANDLE_DEPTH = 0.015  # the fingers close this far below a handle's top
WAY_STEP = 0.02  # m between the ray-cast rows across a carried object's way
WAY_CLEARANCE = 0.02  # m: a carried object's bottom passes this far above what stands on its way
CARRY_STALL_TOL = 0.03  # m: a carry that stalls this near its goal over the target is taken as there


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
        self._by_handle: set[str] = set()  # grasped by their handle: too wide to grasp whole, or put behind a door
        self._through_door: set[PickPlace] = set()  # steps into a region behind a hinged door's opening
        self._spread: dict[str, np.ndarray] = {}  # per shared region, the axis its objects stand along
        self.hand: Hand | None = None  # made at `reset`, from the scene in its initial state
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
            if isinstance(step, PickPlace) and not _rim_grasped(step.obj):
                ext, rot = expert.scene.local_extents(step.obj)
                widths = [2 * ext[i] for i in range(3) if abs(rot[2, i]) < 0.7]
                if widths and min(widths) > MAX_GRASP_WIDTH:
                    if step.relation == "on" and _is_table_region(step.target):
                        expert._push.add(step)  # too wide to grasp: slid along the table instead
                    elif expert._handle(step.obj) is not None:
                        expert._by_handle.add(step.obj)  # too wide for the fingers, but it has a handle
                    else:
                        raise UnsupportedTask(
                            f"task {task.name!r}: {step.obj!r} is {min(widths):.2f} m across at its narrowest, "
                            f"wider than the open gripper ({MAX_GRASP_WIDTH} m), has no handle, and "
                            f"{step.target!r} is not a table region it could be pushed to"
                        )
            if isinstance(step, PickPlace) and step.relation == "in" and _door_owner(expert.scene, step.target):
                # The hand cannot follow it in under the enclosure's ceiling: held by its handle, set down
                # inside the front edge and pushed in (enclosure.py).
                check_region(expert.scene, step.target)
                if expert._handle(step.obj) is None:
                    raise UnsupportedTask(
                        f"task {task.name!r}: {step.obj!r} into {step.target!r} is not scripted: that region is "
                        f"behind a hinged door, the hand does not fit through the opening with an object held "
                        "from above, and the object has no handle to hold it by from in front of the opening"
                    )
                expert._by_handle.add(step.obj)
                expert._through_door.add(step)
            if isinstance(step, TurnOn):
                Knob.of(expert.scene, step.fixture)  # raises UnsupportedTask for a fixture without a knob
            if isinstance(step, OpenDrawer):
                Drawer.of(expert.scene, step.region)  # likewise for a region without a drawer joint
            if isinstance(step, PickPlace) and _is_drawer_region(step.target):
                Drawer.of(expert.scene, step.target)
            if isinstance(step, Close):
                expert._closer(step)  # raises UnsupportedTask for a target with neither a drawer nor a door
        return expert

    def reset(self, obs=None) -> None:
        """Start the plan from the current simulator state (call after set_init_state)."""
        self.scene = Scene(self.env)
        self.hand = Hand(self.scene, self.config)
        self._skills = self._run_plan()
        self._spread = {}
        self.phase = "start"

    def act(self, obs=None) -> np.ndarray:
        """The next (7,) action: delta position, delta axis-angle (both scaled to [-1, 1]), gripper."""
        if self._skills is None:
            self.reset(obs)
        return next(self._skills)

    # --- plan ------------------------------------------------------------------------------------
    def _run_plan(self) -> Iterator[np.ndarray]:
        # Each step is checked with LIBERO's own predicate before it starts: a step already true is
        # skipped (the first object's place can knock the second in, a stove can start on).
        # A later step can undo an earlier one (the second pot knocks the first off), so the plan is gone
        # through again while time is left.
        for _ in range(self.config.step_tries):
            for step in self.plan:
                if not self.holds(step):
                    yield from self._run_step(step)
            if all(self.holds(step) for step in self.plan):
                break
        self.phase = "done"
        while True:
            yield self.hand.hold(OPEN)

    def _run_step(self, step: Step) -> Iterator[np.ndarray]:
        if step in self._push:
            yield from push_to_region(self, step)
        elif isinstance(step, PickPlace):
            yield from self._pick_place(step)
        elif isinstance(step, OpenDrawer):
            yield from self._open_drawer(step)
        elif isinstance(step, TurnOn):
            yield from self._turn_on(step)
        elif isinstance(step, Close):
            yield from self._closer(step)

    def holds(self, step: Step) -> bool:
        """Whether the step's BDDL predicate holds now, by LIBERO's own check."""
        return bool(self.scene.env._eval_predicate(step_predicate(step)))

    def _closer(self, step: Close) -> Iterator[np.ndarray]:
        """The skill that shuts `step.target`: a drawer by its region site, a hinged door by its fixture."""
        if _is_drawer_region(step.target):
            return close_drawer(self, Drawer.of(self.scene, step.target))
        return close_door(self, Door.of(self.scene, step.target))

    # --- skills ----------------------------------------------------------------------------------
    def _pick_place(self, step: PickPlace) -> Iterator[np.ndarray]:
        if step.relation == "in" and _is_drawer_region(step.target) and not self._drawer_open(step.target):
            # Open, the drawer may overhang the object; if it leaves no side to grasp from, slide the
            # object out from under it first (planned with the drawer looked at as if open).
            drawer = Drawer.of(self.scene, step.target)
            with self.scene.joint_at(drawer.joint, drawer.open_qpos):
                shift = nudge_shift(self, step.obj) if _rim_grasped(step.obj) else None
            if shift is not None and np.any(shift):
                yield from nudge(self, step.obj, shift)
            yield from self._open_drawer(OpenDrawer(step.target))
        if step in self._through_door:
            why = why_not_through(self.scene, step, self._handle(step.obj))
            if why is not None:
                self.phase = f"not put in: {why}"
                return
        for _ in range(self.config.retries + 1):
            held = yield from self._pick(step.obj)
            if not held:
                continue
            if step in self._through_door:
                placed = yield from put_through_opening(self, step, self._handle(step.obj))
            else:
                placed = yield from self._place(step)
            if placed:
                return

    def _pick(self, obj: str):
        """Grasp `obj` from above and lift it; returns whether it came up with the hand."""
        cfg, sc = self.config, self.scene
        self.phase = f"pick {obj}"
        box = sc.box(obj)
        grasp_xy, closing = self._grasp_xy_and_axis(obj, box)
        grasp_z = max(box.hi[2] - cfg.grasp_depth, box.lo[2] + cfg.floor_clearance)
        if obj in self._by_handle:
            handle = sc.geom_box(np.array([self._handle(obj)]))
            grasp_z = float(handle.hi[2]) - HANDLE_DEPTH
        slide = lift_slide(self, obj)  # planned with the object at rest
        above = max(box.hi[2] + cfg.approach_height, sc.eef_pos()[2])
        yield from self.hand.move(np.r_[sc.eef_pos()[:2], above], OPEN, closing, tol=0.03)
        yield from self.hand.move(np.r_[grasp_xy, above], OPEN, closing)
        yield from self.hand.move(np.r_[grasp_xy, grasp_z], OPEN, closing, tol=0.005)
        for _ in range(cfg.close_steps):
            yield self.hand.toward(np.r_[grasp_xy, grasp_z], CLOSE, closing)
        z0 = sc.box(obj).lo[2]
        if np.any(slide):  # out from under what overhangs it, along its floor, before it rises
            yield from self.hand.move(np.r_[grasp_xy + slide, grasp_z + 0.003], CLOSE, closing, tol=0.005)
        lift = np.r_[sc.eef_pos()[:2], grasp_z + 0.08]
        yield from self.hand.move(lift, CLOSE, closing, tol=0.02)
        return sc.box(obj).lo[2] > z0 + 0.03 and sc.finger_gap() > 0.002

    def _place(self, step: PickPlace):
        """Carry the held object over the target, lower and release it; False if it slipped on the way."""
        cfg, sc = self.config, self.scene
        self.phase = f"place {step.obj} {step.relation} {step.target}"
        target_xy, target_top = self._target_point(step)
        below = sc.eef_pos()[2] - sc.box(step.obj).lo[2]  # hand height above the held object's bottom
        carry_z = max(sc.eef_pos()[2], target_top + cfg.clearance + below)
        grip = sc.eef_pos() - sc.body_pos(step.obj)  # the held object's offset from the hand
        # What stands on the way is cleared too: a bowl lifted from a drawer by the lift's 8 cm still hangs
        # below the drawer's front wall, which then pulls it out of the fingers (seen in the sim).
        start = sc.box(step.obj).center[:2]
        way = (target_xy - start) / (np.linalg.norm(target_xy - start) + 1e-9)
        until, tops = self._way_tops(step.obj, target_xy)
        yield from self.hand.move(np.r_[sc.eef_pos()[:2], max(carry_z, tops.max(initial=-np.inf) + below)], CLOSE,
                                  None, tol=0.02)
        errors: list[float] = []
        for _ in range(cfg.waypoint_steps * 2):
            offset = sc.eef_pos()[:2] - sc.body_pos(step.obj)[:2]
            if np.linalg.norm(sc.eef_pos() - sc.body_pos(step.obj) - grip) > 0.04:
                # Dropped: the object no longer moves with the hand (chasing it would run away).
                for _ in range(cfg.open_steps):
                    yield self.hand.hold(OPEN)
                return False
            # Over what is still ahead only: past the wall the hand comes back down to the carry height.
            ahead = tops[until >= float(np.dot(sc.box(step.obj).center[:2] - start, way))]
            goal = np.r_[target_xy + offset, max(carry_z, ahead.max(initial=-np.inf) + below)]
            errors.append(float(np.linalg.norm(goal - sc.eef_pos())))
            # Near enough, or stuck a centimetre short: a bowl lifted out of a top drawer is carried high, and
            # over a far plate the arm then stands stretched, its elbow at the joint limit (seen for 150 steps).
            if errors[-1] < cfg.tol or (stalled(errors) and errors[-1] < CARRY_STALL_TOL):
                break
            yield self.hand.toward(goal, CLOSE, None)
        release = target_top + cfg.release_height + (0.02 if step.relation == "in" else 0.0)
        errors = []
        for _ in range(cfg.waypoint_steps):
            if sc.box(step.obj).lo[2] <= release:
                break
            offset = sc.eef_pos()[:2] - sc.body_pos(step.obj)[:2]
            goal = np.r_[target_xy + offset, release + below - 0.01]
            errors.append(float(np.linalg.norm(goal - sc.eef_pos())))
            if stalled(errors):  # resting on something already: let go here rather than wait out the steps
                break
            yield self.hand.toward(goal, CLOSE, None)
        for _ in range(cfg.open_steps):
            yield self.hand.hold(OPEN)
        yield from self.hand.move(sc.eef_pos() + np.r_[0, 0, 0.08], OPEN, None, tol=0.02)
        return True

    def _way_tops(self, obj: str, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The heights the held `obj`'s bottom must clear on the straight way to `target_xy`, row by row
        across the way (WAY_STEP apart): how far along the way (m) its centre still has each row under its
        footprint (n,), and the tallest thing in that row plus WAY_CLEARANCE (n,). The rows of the last
        footprint before the target are left out: there it comes down."""
        sc = self.scene
        box = sc.box(obj)
        start, radius = box.center[:2], float(max(box.size[:2])) / 2
        way = np.asarray(target_xy) - start
        length = float(np.linalg.norm(way))
        u = way / (length + 1e-9)
        across = np.array([-u[1], u[0]])
        until, tops = [], []
        for d in np.arange(-radius, length - radius, WAY_STEP):
            points = [start + u * d + across * a for a in np.linspace(-radius, radius, 5)]
            top = sc.surface_top(points, float(box.hi[2]) + 0.3, float(box.lo[2]) - 0.3, exclude=obj)
            if top is not None:
                until.append(d + radius)
                tops.append(top + WAY_CLEARANCE)
        return np.asarray(until), np.asarray(tops)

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
        if obj in self._by_handle:
            # Fingers either side of the handle, closing across the line from the body's middle to it.
            handle = sc.geom_box(np.array([self._handle(obj)]))
            radial = handle.center[:2] - box.center[:2]
            return handle.center[:2], np.array([-radial[1], radial[0]]) / (np.linalg.norm(radial) + 1e-9)
        if _rim_grasped(obj):
            # A bowl or a mug is grasped by its rim: one finger inside, one outside, closing along the radius.
            return self._rim_grasp(obj, box)
        ext, rot = sc.local_extents(obj)
        horizontal = [i for i in range(3) if abs(rot[2, i]) < 0.7]
        if not horizontal:
            return box.center[:2], np.array([1.0, 0.0])
        i = min(horizontal, key=lambda k: ext[k])
        axis = rot[:2, i] / (np.linalg.norm(rot[:2, i]) + 1e-9)
        return box.center[:2], axis

    def _handle(self, obj: str) -> int | None:
        """The geom of `obj` to grasp it by when it is too wide: of the solid geoms whose top is within
        HANDLE_BAND of the object's top, the one standing farthest out from the middle (a moka pot's
        handle: its spout stands out less), if it is narrow enough for the fingers."""
        sc = self.scene
        geoms = sc._geoms[obj]
        geoms = geoms[np.asarray(sc.mj_model.geom_contype)[geoms] != 0]
        box = sc.box(obj)
        boxes = {int(g): sc.geom_box(np.array([g])) for g in geoms}
        upper = {g: b for g, b in boxes.items() if b.hi[2] > box.hi[2] - HANDLE_BAND}
        if not upper:
            return None
        g = max(upper, key=lambda k: np.linalg.norm(upper[k].center[:2] - box.center[:2]))
        return g if min(upper[g].size[:2]) < MAX_GRASP_WIDTH / 2 else None

    def _rim_grasp(self, obj: str, box) -> tuple[np.ndarray, np.ndarray]:
        """The rim point to grasp and the radial closing axis: the side nearest the hand whose outer
        finger has a free way down (a drawer wall or a neighbour can stand right beside a bowl) and,
        where some side allows it, whose hand has one too (an opened drawer can overhang the bowl)."""
        center = box.center[:2]
        radius = min(box.size[0], box.size[1]) / 2
        fingers_free, hand_free = self.hand.rim_sides(obj, box, center)
        toward_hand = self.scene.eef_pos()[:2] - center
        choice = (hand_free or fingers_free or [toward_hand / (np.linalg.norm(toward_hand) + 1e-9)])[0]
        return center + choice * (radius - 0.015), choice

    def _target_point(self, step: PickPlace) -> tuple[np.ndarray, float]:
        """The target's xy (where the object's body goes) and the height of its top surface."""
        sc, name = self.scene, step.target
        if sc.has_body(name):
            return sc.body_pos(name)[:2], float(sc.box(name).hi[2])
        pos = sc.site_pos(name)
        shared = [s for s in self.plan if isinstance(s, PickPlace) and s.target == name and s.relation == "on"]
        if len(shared) > 1 and step in shared:
            # Several objects on one region (two moka pots on the stove): side by side across the first
            # one's long axis, SPREAD apart, rather than all on the region's middle.
            if name not in self._spread:
                ext, rot = sc.local_extents(shared[0].obj)
                horizontal = [i for i in range(3) if abs(rot[2, i]) < 0.7]
                long = rot[:2, max(horizontal, key=lambda k: ext[k])]
                self._spread[name] = np.array([-long[1], long[0]]) / (np.linalg.norm(long) + 1e-9)
            k = shared.index(step) - (len(shared) - 1) / 2
            return pos[:2] + self._spread[name] * k * SPREAD, float(pos[2])
        if _is_drawer_region(name):  # the drawer's walls, not the region's middle: the carried object clears them
            drawer = Drawer.of(sc, name)
            # Toward the drawer's front: an open drawer's middle can lie under the cabinet's next drawer,
            # which the hand above the object runs into (a bottom drawer's place then stalls for seconds).
            half = float(np.abs(sc.site_size(name)[:2]) @ np.abs(drawer.opening[:2]))
            return pos[:2] + drawer.opening[:2] * max(0.0, half - DRAWER_PLACE_INSET), drawer.top()
        owner = next((b for b in sorted(sc.env.obj_body_id, key=len, reverse=True) if name.startswith(b)), None)
        if owner is not None and name.endswith("contain_region"):
            return pos[:2], float(sc.box(owner).hi[2])
        return pos[:2], float(pos[2])

    def _drawer_open(self, region: str) -> bool:
        return bool(self.scene.object_state(region).is_open())


def _door_owner(scene, region: str) -> bool:
    """Whether the region site `region` belongs to a fixture with a hinged door (a microwave's heating region)."""
    parent = region_owner(scene, region)
    if parent is None:
        return False
    try:
        Door.of(scene, parent)
    except UnsupportedTask:
        return False
    return True


def _rim_grasped(obj: str) -> bool:
    """Bowls and mugs are grasped by the rim (one finger inside): their walls are thin, their tops open."""
    return "bowl" in obj or "mug" in obj


def _is_drawer_region(name: str) -> bool:
    """A cabinet's drawer interior (`..._top_region`), not its top surface (`..._top_side`)."""
    parts = name.rsplit("_", 2)
    return "cabinet" in name and parts[-1] == "region" and parts[-2] in ("top", "middle", "bottom")


def _is_table_region(name: str) -> bool:
    """A region site drawn on the table (`main_table_stove_front_region`), where a pushed object can go."""
    return name.endswith("_region") and "table" in name.split("_")[:2]
