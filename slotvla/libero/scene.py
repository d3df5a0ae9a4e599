"""Privileged geometry of a live LIBERO scene, read from the MuJoCo state (numpy only).

The scripted expert plans from these numbers instead of from images: where each object's body is,
the world-frame box around its geoms, where a region site sits, and the gripper's pose.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """An axis-aligned world-frame box, metres."""

    lo: np.ndarray  # (3,)
    hi: np.ndarray  # (3,)

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def corners_xy(self) -> np.ndarray:
        """(4, 2) the box's corners seen from above."""
        return np.array([[x, y] for x in (self.lo[0], self.hi[0]) for y in (self.lo[1], self.hi[1])])


class Scene:
    """Read-only views of one env's simulator: bodies, geoms, sites and the robot's hand."""

    def __init__(self, env):
        self.env = env.env if hasattr(env, "env") and hasattr(env.env, "sim") else env
        self.sim = self.env.sim
        model = self.sim.model
        self.mj_model = model._model if hasattr(model, "_model") else model  # the raw mujoco.MjModel
        parents = np.asarray(self.mj_model.body_parentid)
        self._geoms: dict[str, np.ndarray] = {}
        for name, body in self.env.obj_body_id.items():
            sub = _subtree(parents, body)
            geoms = np.flatnonzero(np.isin(np.asarray(self.mj_model.geom_bodyid), sub))
            self._geoms[name] = geoms
        self._grip_site = model.site_name2id("gripper0_grip_site")

    # --- the robot -------------------------------------------------------------------------------
    def eef_pos(self) -> np.ndarray:
        """(3,) world position of the grip site between the fingertips."""
        return np.array(self.sim.data.site_xpos[self._grip_site])

    def eef_rot(self) -> np.ndarray:
        """(3, 3) world rotation of the grip site."""
        return np.array(self.sim.data.site_xmat[self._grip_site]).reshape(3, 3)

    def finger_gap(self) -> float:
        """Distance between the two finger joints (m); about 0.08 open, near 0 closed on nothing."""
        robot = self.env.robots[0]
        qpos = self.sim.data.qpos[robot._ref_gripper_joint_pos_indexes]
        return float(abs(qpos[0] - qpos[1]))

    # --- objects, fixtures and sites -------------------------------------------------------------
    def has_body(self, name: str) -> bool:
        return name in self.env.obj_body_id

    def body_pos(self, name: str) -> np.ndarray:
        """(3,) world position of an object's or fixture's root body."""
        return np.array(self.sim.data.body_xpos[self.env.obj_body_id[name]])

    def body_rot(self, name: str) -> np.ndarray:
        """(3, 3) world rotation of an object's or fixture's root body."""
        return np.array(self.sim.data.body_xmat[self.env.obj_body_id[name]]).reshape(3, 3)

    def box(self, name: str, collision_only: bool = True) -> Box:
        """World-frame box around the geoms of a body and its children."""
        geoms = self._geoms[name]
        if collision_only:
            solid = geoms[np.asarray(self.mj_model.geom_contype)[geoms] != 0]
            geoms = solid if len(solid) else geoms
        return self.geom_box(geoms)

    def geom_box(self, geoms: np.ndarray) -> Box:
        """The world-frame box around the geoms with these ids, as they are now."""
        corners = []
        aabb = np.asarray(self.mj_model.geom_aabb)[geoms]  # (n, 6): centre xyz, half sizes xyz, geom frame
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])  # (8, 3)
        for g, box in zip(geoms, aabb, strict=True):
            local = box[:3] + signs * box[3:]  # (8, 3)
            rot = np.asarray(self.sim.data.geom_xmat[g]).reshape(3, 3)
            corners.append(local @ rot.T + np.asarray(self.sim.data.geom_xpos[g]))
        pts = np.concatenate(corners)
        return Box(pts.min(0), pts.max(0))

    def local_extents(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Half extents (3,) of the body's geoms along the body's own axes, and those axes (3, 3) as columns."""
        rot = self.body_rot(name)
        origin = self.body_pos(name)
        geoms = self._geoms[name]
        solid = geoms[np.asarray(self.mj_model.geom_contype)[geoms] != 0]
        geoms = solid if len(solid) else geoms
        aabb = np.asarray(self.mj_model.geom_aabb)[geoms]
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        pts = []
        for g, box in zip(geoms, aabb, strict=True):
            local = box[:3] + signs * box[3:]
            grot = np.asarray(self.sim.data.geom_xmat[g]).reshape(3, 3)
            world = local @ grot.T + np.asarray(self.sim.data.geom_xpos[g])
            pts.append((world - origin) @ rot)  # into the body frame
        pts = np.concatenate(pts)
        return (pts.max(0) - pts.min(0)) / 2, rot

    def body_box(self, body_name: str) -> Box:
        """World-frame box around the collision geoms of one named MuJoCo body (e.g. a stove's knob)."""
        body = self.sim.model.body_name2id(body_name)
        geoms = np.flatnonzero(np.asarray(self.mj_model.geom_bodyid) == body)
        solid = geoms[np.asarray(self.mj_model.geom_contype)[geoms] != 0]
        return self.geom_box(solid if len(solid) else geoms)

    def joint_qpos(self, joint_name: str) -> float:
        """Position of a one-dof joint (a drawer's slide, a knob's hinge)."""
        return float(self.sim.data.qpos[self.sim.model.get_joint_qpos_addr(joint_name)])

    def first_hit(self, start: np.ndarray, end: np.ndarray, exclude: str | None = None) -> float | None:
        """Fraction of the way from `start` to `end` where the segment first meets a geom, or None.

        The robot's own geoms are looked through (the hand may hang over the spot it will go to), and
        so is the body `exclude` (the object about to be grasped).
        """
        import mujoco

        model, data = self.mj_model, self.sim.data._data if hasattr(self.sim.data, "_data") else self.sim.data
        vec = np.asarray(end, dtype=np.float64) - np.asarray(start, dtype=np.float64)
        length = float(np.linalg.norm(vec))
        skip = self.env.obj_body_id[exclude] if exclude else -1
        done, point = 0.0, np.asarray(start, dtype=np.float64).copy()
        for _ in range(8):
            geom = np.array([-1], dtype=np.int32)
            dist = mujoco.mj_ray(model, data, point, vec / length, None, 1, skip, geom)
            if geom[0] < 0 or done + dist > length:
                return None
            body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[geom[0]])) or ""
            if not body.startswith(("robot", "gripper", "mount")):
                return (done + dist) / length
            done += dist + 1e-4  # look past the robot's own geom
            point = np.asarray(start) + vec / length * done
        return None

    def column_free(self, points, top: float, bottom: float, exclude: str | None = None) -> bool:
        """Whether vertical segments at each (2,) xy in `points`, from height `top` down to `bottom`, meet
        nothing but the robot and `exclude`."""
        return all(self.first_hit(np.r_[p, top], np.r_[p, bottom], exclude=exclude) is None for p in points)

    def surface_top(self, points, top: float, bottom: float, exclude: str | None = None) -> float | None:
        """The highest point at which vertical segments at each (2,) xy in `points`, from height `top` down
        to `bottom`, first meet something other than the robot and `exclude`; None if none meets anything."""
        hits = [self.first_hit(np.r_[p, top], np.r_[p, bottom], exclude=exclude) for p in points]
        heights = [top + (bottom - top) * h for h in hits if h is not None]
        return max(heights) if heights else None

    @contextmanager
    def joint_at(self, joint_name: str, value: float):
        """Look at the scene with one joint moved (e.g. a drawer opened) and put everything back after.

        Only positions are recomputed (mj_forward); the saved state and the solver's warm start are
        restored, so the simulation goes on exactly as if nothing had been looked at."""
        import mujoco

        model, data = self.mj_model, self.sim.data._data if hasattr(self.sim.data, "_data") else self.sim.data
        addr = self.sim.model.get_joint_qpos_addr(joint_name)
        qpos, warm = np.array(data.qpos), np.array(data.qacc_warmstart)
        try:
            data.qpos[addr] = value
            mujoco.mj_forward(model, data)
            yield self
        finally:
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            data.qacc_warmstart[:] = warm

    def site_pos(self, name: str) -> np.ndarray:
        """(3,) world position of a named site (LIBERO regions are sites)."""
        return np.array(self.sim.data.get_site_xpos(name))

    def site_size(self, name: str) -> np.ndarray:
        """(3,) half sizes of a site (a region's extent)."""
        return np.array(self.sim.model.site_size[self.sim.model.site_name2id(name)])

    def has_site(self, name: str) -> bool:
        return name in self.sim.model.site_names

    def object_state(self, name: str):
        """LIBERO's own object-state object (contact, containment, joint queries)."""
        return self.env.object_states_dict[name]


def _subtree(parents: np.ndarray, root: int) -> np.ndarray:
    """Body ids of `root` and all its descendants."""
    inside = np.zeros(len(parents), dtype=bool)
    inside[root] = True
    for b in range(len(parents)):  # MuJoCo orders bodies parent-before-child
        if b != root and inside[parents[b]]:
            inside[b] = True
    return np.flatnonzero(inside)
