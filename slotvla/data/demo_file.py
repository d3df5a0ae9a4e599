"""Demonstration files in LIBERO's own HDF5 layout, written one episode at a time so a run resumes.

    {root}/{suite}/{task_name}_demo.hdf5
      data/                attrs: env_args, problem_info (JSON), bddl_file_name, suite, task_id,
                                  task_name, tries (JSON {init_index: [success, steps]})
      data/demo_N/         attrs: num_samples, init_index, fixtures (JSON {name: [x, y, z, qw, qx, qy, qz]})
        actions (T, 7)  states (T, state_dim)  rewards (T,)  dones (T,)  robot_states (T, 9)
        executed_actions (T, 7): only in a file recorded with action noise (attr action_noise, JSON):
                         what ran; `actions` are then the expert's clean labels
        obs/{ee_pos, ee_ori, ee_states, gripper_states, joint_states}

Original LIBERO demo files have the same groups (plus images under obs/), so both kinds go through
`slotvla annotate` alike; `task_of_file` finds the task from `bddl_file_name` in either.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from slotvla.data.recording import RecordedEpisode

COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


def demo_path(root: str | os.PathLike, suite: str, task_name: str) -> Path:
    """Where the demos of one task live."""
    return Path(root) / suite / f"{task_name}_demo.hdf5"


def open_h5(path: str | os.PathLike, mode: str = "r", wait_s: float = 300.0):
    """h5py.File, waiting while another process holds the file's lock (a writer appends briefly)."""
    import time

    import h5py

    deadline = time.monotonic() + wait_s
    while True:
        try:
            return h5py.File(path, mode)
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


_open = open_h5


def init_file(path: Path, task, env_kwargs: dict, action_noise: dict | None = None) -> None:
    """Create the file with the env metadata LIBERO's replay scripts read, unless it exists.

    `action_noise` (ActionNoise.as_dict(), None for none) is kept in the file, and a file that exists
    must have been recorded with the same, so that one file never mixes two kinds of demo.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    wanted = json.dumps(action_noise, sort_keys=True) if action_noise else ""
    with _open(path, "a") as f:
        data = f.require_group("data")
        if "env_args" in data.attrs:
            have = str(data.attrs.get("action_noise", ""))
            if have != wanted:
                raise ValueError(
                    f"{path} was recorded with action_noise {have or 'none'}, this run asks for "
                    f"{wanted or 'none'}: give the same noise flags, or another --out"
                )
            return
        if wanted:
            data.attrs["action_noise"] = wanted
        data.attrs["env_args"] = json.dumps(
            {"type": 1, "env_name": "ControlEnv", "problem_name": task.name, "env_kwargs": env_kwargs}
        )
        data.attrs["problem_info"] = json.dumps(
            {"problem_name": task.name, "domain_name": "robosuite", "language_instruction": task.instruction}
        )
        data.attrs["bddl_file_name"] = f"{task.problem_folder}/{task.bddl_file}"
        data.attrs["suite"] = task.suite
        data.attrs["task_id"] = task.task_id
        data.attrs["task_name"] = task.name
        data.attrs["tries"] = "{}"
        data.attrs["macros_image_convention"] = "opengl"


def tries(path: str | os.PathLike) -> dict[int, tuple[bool, int]]:
    """Every initial state tried so far: init_index -> (success, steps)."""
    path = Path(path)
    if not path.exists():
        return {}
    with _open(path, "r") as f:
        raw = json.loads(f["data"].attrs.get("tries", "{}"))
    return {int(k): (bool(v[0]), int(v[1])) for k, v in raw.items()}


def append_episode(path: Path, episode: RecordedEpisode, cpu_s: float = 0.0) -> None:
    """Record one try; a successful one is also stored as the next `demo_N`. `cpu_s`, the CPU seconds
    the try cost, is added to the file's `cpu_s` (every try of every run), so the cost of a file filled
    over many resumed runs is in the file."""
    with _open(path, "a") as f:
        data = f["data"]
        record = json.loads(data.attrs["tries"])
        if episode.success:
            n = len([k for k in data if k.startswith("demo_")])
            g = data.create_group(f"demo_{n}")
            g.attrs["num_samples"] = episode.steps
            g.attrs["init_index"] = episode.init_index
            if episode.fixtures is not None:
                g.attrs["fixtures"] = json.dumps(episode.fixtures)
            g.create_dataset("actions", data=episode.actions, **COMPRESSION)
            if episode.executed_actions is not None:
                g.create_dataset("executed_actions", data=episode.executed_actions, **COMPRESSION)
            g.create_dataset("states", data=episode.states, **COMPRESSION)
            g.create_dataset("rewards", data=episode.rewards, **COMPRESSION)
            g.create_dataset("dones", data=episode.dones, **COMPRESSION)
            robot = np.concatenate(
                [episode.obs["gripper_states"], episode.obs["ee_pos"], episode.obs["ee_ori"]], axis=1
            )
            g.create_dataset("robot_states", data=robot, **COMPRESSION)
            for key, value in episode.obs.items():
                g.create_dataset(f"obs/{key}", data=value, **COMPRESSION)
        # Written after the demo so that a crash in between re-runs the try instead of losing it.
        record[str(episode.init_index)] = [bool(episode.success), int(episode.steps)]
        data.attrs["tries"] = json.dumps(record, sort_keys=True)
        data.attrs["cpu_s"] = float(data.attrs.get("cpu_s", 0.0)) + float(cpu_s)
        data.attrs["cpu_s_tries"] = int(data.attrs.get("cpu_s_tries", 0)) + 1


def recorded_cpu_s(path: str | os.PathLike) -> tuple[float, int]:
    """(CPU seconds, tries) recorded in one demo file over all its runs; tries recorded before files
    kept their cost are not counted in either."""
    with _open(Path(path), "r") as f:
        data = f["data"]
        return float(data.attrs.get("cpu_s", 0.0)), int(data.attrs.get("cpu_s_tries", 0))


def demo_keys(f) -> list[str]:
    """`demo_N` keys of an open file in numeric order."""
    return sorted((k for k in f["data"] if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))


def task_of_file(f):
    """The TaskSpec a demo file belongs to, from its `suite`/`task_id` attrs or its `bddl_file_name`."""
    from slotvla.libero.env import suite_tasks

    data = f["data"]
    if "suite" in data.attrs and "task_id" in data.attrs:
        return suite_tasks(str(data.attrs["suite"]))[int(data.attrs["task_id"])]
    bddl = Path(str(data.attrs["bddl_file_name"]))
    suite = bddl.parent.name
    for task in suite_tasks(suite):
        if task.bddl_file == bddl.name:
            return task
    raise ValueError(f"bddl_file_name {str(bddl)!r}: no task of suite {suite!r} has that BDDL file")


def copy_demos(src: str | os.PathLike, dst: str | os.PathLike, first: int) -> int:
    """Copy a demo file with only its first `first` demos (all attrs, the `tries` record included).

    For shipping a small, replayable sample; returns the number of demos copied.
    """
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    with open_h5(src, "r") as s, open_h5(dst, "w") as d:
        data = d.create_group("data")
        data.attrs.update(dict(s["data"].attrs))
        keys = demo_keys(s)[:first]
        for key in keys:
            s.copy(s["data"][key], data, name=key)
    return len(keys)
