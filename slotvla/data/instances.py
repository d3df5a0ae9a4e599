"""From MuJoCo instance segmentation to LIBERO+ objects: one id per BDDL object, plus `robot` (numpy only).

robosuite's `instance` segmentation labels pixel p with 1 + the index of its model instance in
`env.model.instances_to_ids` (0 is background). Several instances may belong to one BDDL object
(an instance name that starts with the object's name), and the gripper is one instance whose name
depends on the robot (`PandaGripper0`). This module builds a lookup table that merges them into the
task's object list, so ids are fixed by the task, not by the renderer, and stable over an episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROBOT = "robot"


@dataclass(frozen=True)
class ObjectTable:
    """The objects of one task: names[g] has instance id g + 1 in every frame; 0 is background."""

    names: tuple[str, ...]  # BDDL object and fixture names (the table excluded), then "robot"
    relevant: tuple[bool, ...]  # the BDDL :obj_of_interest (regions resolved to their owner) and robot
    lut: np.ndarray  # (n_render_ids + 1,) uint8: renderer instance id -> g + 1, or 0 for background


def bddl_objects(parsed_problem: dict) -> list[str]:
    """Object then fixture names in BDDL order, leaving out the table (it is the scene, not an object)."""
    names: list[str] = []
    for group in ("objects", "fixtures"):
        for category, instances in parsed_problem.get(group, {}).items():
            if category in ("table", "floor"):
                continue
            names.extend(instances)
    return names


def relevant_objects(parsed_problem: dict, names: list[str]) -> set[str]:
    """Names flagged task-relevant: each :obj_of_interest entry, a region mapped to the object owning it."""
    out = {ROBOT}
    for entry in parsed_problem.get("obj_of_interest", []):
        owner = _owner(entry, names)
        if owner is not None:
            out.add(owner)
    return out


def object_table(inner_env, parsed_problem: dict) -> ObjectTable:
    """Merge the renderer's instances of `inner_env` (the robosuite env) into the task's objects."""
    names = [*bddl_objects(parsed_problem), ROBOT]
    instances = list(inner_env.model.instances_to_ids.keys())
    lut = np.zeros(len(instances) + 1, dtype=np.uint8)
    for i, inst in enumerate(instances):
        # The arm and its mount stay background: the paper labels the gripper, not the whole robot.
        target = ROBOT if "Gripper" in inst else _owner(inst, names[:-1])
        if target is not None:
            lut[i + 1] = names.index(target) + 1
    relevant = relevant_objects(parsed_problem, names)
    return ObjectTable(tuple(names), tuple(n in relevant for n in names), lut)


def _owner(name: str, names: list[str]) -> str | None:
    """The object `name` is, or belongs to (the longest object name it starts with)."""
    matches = [n for n in names if name == n or name.startswith(n + "_")]
    return max(matches, key=len) if matches else None


def merge_segmentation(seg: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """(H, W) renderer ids -> (H, W) uint8 task ids (0 background)."""
    seg = np.asarray(seg).reshape(seg.shape[0], seg.shape[1])
    return lut[np.clip(seg, 0, len(lut) - 1)]


def boxes_from_ids(ids: np.ndarray, n_objects: int) -> tuple[np.ndarray, np.ndarray]:
    """Tight boxes of each object's pixels: (G, 4) float32 cx, cy, w, h in [0, 1], and (G,) visible.

    A box spans whole pixels, so a one-pixel object has w = h = 1/W.
    """
    h, w = ids.shape
    boxes = np.zeros((n_objects, 4), dtype=np.float32)
    valid = np.zeros(n_objects, dtype=bool)
    for g in range(n_objects):
        ys, xs = np.nonzero(ids == g + 1)
        if len(xs) == 0:
            continue
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        boxes[g] = [(x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h]
        valid[g] = True
    return boxes, valid
