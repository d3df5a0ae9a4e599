"""The paper's Table "Statistics of LIBERO+" computed from LIBERO+ files (numpy + h5py).

Per suite: tasks; object layouts (distinct initial arrangements: the multiset of BDDL regions the
:init places things on, so tasks that differ only in which object stands where share a layout);
objects (distinct BDDL object and fixture names over the suite, without the table and the robot);
the least and most task-relevant objects of a task (robot included, as the paper counts it); frames
(kept frames); bboxes (visible object boxes, robot included) and tr_bboxes (those of relevant objects).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from slotvla.data.instances import ROBOT

# The paper's column order: L-Object, L-Goal, L-Spatial, L-Long.
_PAPER_ORDER = {"libero_object": 0, "libero_goal": 1, "libero_spatial": 2, "libero_10": 3, "libero_90": 4}

KEYS = ("tasks", "object_layouts", "objects", "tr_objects_min", "tr_objects_max", "frames", "bboxes", "tr_bboxes")


def layout_signature(initial_state: list[list[str]]) -> tuple[str, ...]:
    """What an initial arrangement looks like without naming who stands where: its sorted target regions."""
    return tuple(sorted(p[-1] for p in initial_state if p and p[0].lower() in ("on", "in")))


def _initial_state(suite: str, task_name: str) -> list[list[str]]:
    from libero.libero.envs.bddl_utils import robosuite_parse_problem

    from slotvla.libero.env import suite_tasks

    for task in suite_tasks(suite):
        if task.name == task_name:
            return robosuite_parse_problem(task.bddl_path)["initial_state"]
    raise ValueError(f"task {task_name!r} is not in suite {suite!r}")


def suite_stats(root: str | Path) -> dict[str, dict]:
    """{suite: {key: value for key in KEYS} plus `episodes`} for every SUITE/TASK.hdf5 under root."""
    import h5py

    acc: dict[str, dict] = defaultdict(
        lambda: {"tasks": set(), "layouts": set(), "objects": set(), "tr": [], "frames": 0, "bboxes": 0,
                 "tr_bboxes": 0, "episodes": 0}
    )
    for path in sorted(Path(root).glob("*/*.hdf5")):
        with h5py.File(path, "r") as f:
            suite, task = str(f.attrs["suite"]), str(f.attrs["task_name"])
            names = json.loads(f.attrs["objects"])
            relevant = np.asarray(json.loads(f.attrs["relevant"]), dtype=bool)  # (G,)
            a = acc[suite]
            episodes = [g for g in f.get("data", {}).values() if g.attrs.get("complete", False)]
            if not episodes:
                continue
            a["tasks"].add(task)
            a["layouts"].add(layout_signature(_initial_state(suite, task)))
            a["objects"].update(n for n in names if n != ROBOT)
            a["tr"].append(int(relevant.sum()))
            for g in episodes:
                valid = np.asarray(g["box_valid"])  # (T, G)
                a["frames"] += valid.shape[0]
                a["bboxes"] += int(valid.sum())
                a["tr_bboxes"] += int(valid[:, relevant].sum())
                a["episodes"] += 1
    out = {}
    for suite, a in sorted(acc.items(), key=lambda kv: _PAPER_ORDER.get(kv[0], len(_PAPER_ORDER))):
        out[suite] = {
            "tasks": len(a["tasks"]),
            "object_layouts": len(a["layouts"]),
            "objects": len(a["objects"]),
            "tr_objects_min": min(a["tr"]),
            "tr_objects_max": max(a["tr"]),
            "frames": a["frames"],
            "bboxes": a["bboxes"],
            "tr_bboxes": a["tr_bboxes"],
            "episodes": a["episodes"],
        }
    return out


def format_table(stats: dict[str, dict]) -> str:
    """The paper's table layout: one row per statistic, one column per suite."""
    suites = list(stats)
    rows = [
        ("# Tasks", "tasks"),
        ("# Object Layouts", "object_layouts"),
        ("# Objects", "objects"),
        ("# TR Objects", None),
        ("# Total Frames", "frames"),
        ("# Total BBoxes", "bboxes"),
        ("# TR BBoxes", "tr_bboxes"),
        ("# Episodes", "episodes"),
    ]
    lines = ["| Statistics | " + " | ".join(suites) + " |", "|---" * (len(suites) + 1) + "|"]
    for label, key in rows:
        if key is None:
            cells = [f"{s['tr_objects_min']}-{s['tr_objects_max']}" for s in stats.values()]
        else:
            cells = [f"{s[key]:,}" for s in stats.values()]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
