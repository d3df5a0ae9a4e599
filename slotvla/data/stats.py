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

# The paper's Table "Statistics of LIBERO+" as printed (at its scale: LIBERO's 50 human demos per task).
PAPER = {
    "libero_object": {"tasks": 10, "object_layouts": 1, "objects": 12, "tr_objects_min": 2, "tr_objects_max": 3,
                      "frames": 72_063, "bboxes": 570_328, "tr_bboxes": 285_912},
    "libero_goal": {"tasks": 10, "object_layouts": 1, "objects": 7, "tr_objects_min": 2, "tr_objects_max": 3,
                    "frames": 54_779, "bboxes": 374_692, "tr_bboxes": 130_814},
    "libero_spatial": {"tasks": 10, "object_layouts": 10, "objects": 11, "tr_objects_min": 3, "tr_objects_max": 4,
                       "frames": 47_253, "bboxes": 510_985, "tr_bboxes": 221_468},
    "libero_10": {"tasks": 10, "object_layouts": 9, "objects": 29, "tr_objects_min": 3, "tr_objects_max": 4,
                  "frames": 84_896, "bboxes": 487_333, "tr_bboxes": 257_105},
}  # fmt: skip
TITLES = {"libero_object": "L-Object", "libero_goal": "L-Goal", "libero_spatial": "L-Spatial", "libero_10": "L-Long"}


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


def format_table(stats: dict[str, dict], paper: bool = True) -> str:
    """The paper's table layout: one row per statistic; per suite our column and, with `paper`, the
    paper's beside it. With `paper`, all four of the paper's suites get columns ("-" where `stats` has
    none), then any other suite of `stats`."""
    suites = list(stats)
    if paper:
        suites = list(PAPER) + [s for s in sorted(stats, key=lambda k: _PAPER_ORDER.get(k, 99)) if s not in PAPER]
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
    header = []
    for suite in suites:
        header.append(TITLES.get(suite, suite) if paper else suite)
        if paper and suite in PAPER:
            header.append(f"{TITLES[suite]} (paper)")
    lines = ["| Statistics | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
    for label, key in rows:
        cells = []
        for suite in suites:
            cells.append(_cell(stats.get(suite), key))
            if paper and suite in PAPER:
                cells.append(_cell(PAPER[suite], key))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _cell(column: dict | None, key: str | None) -> str:
    if column is None:
        return "-"
    if key is None:
        return f"{column['tr_objects_min']}-{column['tr_objects_max']}"
    return f"{column[key]:,}" if key in column else "-"


def read_stats_file(path: str | Path) -> dict[str, dict]:
    """The statistics `slotvla stats DIR --json FILE` wrote (e.g. the committed datasets/libero_plus_stats.json)."""
    try:
        stats = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not JSON ({e}); expected what `slotvla stats DIR --json` writes") from None
    if not isinstance(stats, dict) or not stats:
        raise ValueError(f"{path} holds no suites; expected {{suite: {{{', '.join(KEYS)}, episodes}}}}")
    for suite, column in stats.items():
        missing = [k for k in (*KEYS, "episodes") if not isinstance(column, dict) or k not in column]
        if missing:
            raise ValueError(f"{path}: suite {suite!r} lacks {', '.join(missing)}; expected every statistic")
    return stats
