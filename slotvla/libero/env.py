"""Creating LIBERO tasks and environments, inside the process that uses them.

Nothing here may run before a fork: call `prepare_libero_process()` and then these functions in the
worker itself (spawn start method). Imports of LIBERO happen inside the functions for that reason.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from slotvla.libero.process_setup import prepare_libero_process
from slotvla.libero.protocol import check_suite


@dataclass(frozen=True)
class TaskSpec:
    """One LIBERO task: its suite, index within the suite (LIBERO's order), name and instruction."""

    suite: str
    task_id: int
    name: str
    instruction: str
    bddl_file: str
    problem_folder: str

    @property
    def bddl_path(self) -> str:
        from libero.libero import get_libero_path

        return os.path.join(get_libero_path("bddl_files"), self.problem_folder, self.bddl_file)


def _benchmark(suite: str):
    prepare_libero_process()
    from libero.libero import benchmark

    return benchmark.get_benchmark_dict()[check_suite(suite)]()


def suite_tasks(suite: str) -> list[TaskSpec]:
    """All tasks of a suite in LIBERO's own order (the order of its initial-state files)."""
    bench = _benchmark(suite)
    out = []
    for i in range(bench.n_tasks):
        t = bench.get_task(i)
        out.append(TaskSpec(suite, i, t.name, t.language, t.bddl_file, t.problem_folder))
    return out


def table_order(tasks: list[TaskSpec]) -> list[TaskSpec]:
    """Tasks sorted alphabetically by name: the paper's "Task 1-10" numbering."""
    return sorted(tasks, key=lambda t: t.name)


def parse_task_list(suite: str, spec: str) -> list[TaskSpec]:
    """Parse `--tasks`: `all`, or comma-separated 1-based table numbers (`1,2`) or ranges (`1-3`).

    Numbers follow the paper's tables (tasks sorted alphabetically), not LIBERO's internal order.
    """
    ordered = table_order(suite_tasks(suite))
    if spec.strip() == "all":
        return ordered
    chosen: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        lo, _, hi = part.partition("-")
        try:
            numbers = range(int(lo), int(hi or lo) + 1)
        except ValueError:
            raise ValueError(f"--tasks {spec!r}: expected 'all' or numbers like 1,3-5") from None
        for n in numbers:
            if not 1 <= n <= len(ordered):
                raise ValueError(f"--tasks {spec!r}: task {n} is out of range 1-{len(ordered)} for {suite}")
            chosen.append(n)
    return [ordered[n - 1] for n in dict.fromkeys(chosen)]


def initial_states(task: TaskSpec) -> np.ndarray:
    """The suite's fixed initial states for a task, shape (n_states, state_dim); trial i uses row i."""
    bench = _benchmark(task.suite)
    return np.asarray(bench.get_task_init_states(task.task_id))


# Initial-state indices from here on are placements drawn by LIBERO's own samplers (seeded with the
# index), never one of a suite's 50 fixed states, which the evaluation starts from (trial i: state i).
SAMPLED_INIT_BASE = 1000


def sampled_initial_state(env, index: int) -> np.ndarray:
    """A fresh initial state, shape (state_dim,), drawn as LIBERO drew its fixed ones; same index, same state.

    `env.reset()` places every object with the BDDL regions' samplers and adds the robot's
    initialisation noise, all from numpy's global generator, which is seeded here and restored after.

    A fixture's pose is no part of the state (the reset writes it into `model.body_pos`), so the env is
    left with its fixtures where this state has them: load the state with no further `env.reset()`
    (`record_episode(..., reset=False)`), which would move them again. `env` is one `make_env` made,
    whose reset first puts the fixtures back where a freshly loaded model has them (see there).
    """
    if index < SAMPLED_INIT_BASE:
        raise ValueError(f"sampled initial-state index {index} is below {SAMPLED_INIT_BASE}: those name fixed states")
    saved = np.random.get_state()
    np.random.seed(index)
    try:
        env.reset()
        return np.array(env.get_sim_state(), dtype=np.float64)
    finally:
        np.random.set_state(saved)


def fixture_poses(env) -> dict[str, list[float]]:
    """Each fixture's pose as the env has it now: name -> [x, y, z, qw, qx, qy, qz] (m; the model's quaternion).

    No simulator state holds these (a reset writes them into `model.body_pos`), so a demo keeps them to be
    replayed with its fixtures where they were."""
    model = env.env.sim.model
    out = {}
    for name, fixture in env.env.fixtures_dict.items():
        body = model.body_name2id(fixture.root_body)
        out[name] = [float(v) for v in (*model.body_pos[body], *model.body_quat[body])]
    return out


def place_fixtures(env, poses: dict[str, list[float]]) -> None:
    """Put the fixtures where `fixture_poses` found them; call before loading a state recorded with them."""
    model = env.env.sim.model
    for name, pose in poses.items():
        body = model.body_name2id(env.env.fixtures_dict[name].root_body)
        model.body_pos[body] = pose[:3]
        model.body_quat[body] = pose[3:]


def unplace_fixtures(env) -> None:
    """Put every fixture's body back where a freshly loaded model has it (the origin, unrotated)."""
    model = env.env.sim.model
    for fixture in env.env.fixtures_dict.values():
        body = model.body_name2id(fixture.root_body)
        model.body_pos[body] = 0.0
        model.body_quat[body] = (1.0, 0.0, 0.0, 0.0)


def make_env(
    task: TaskSpec,
    cameras: tuple[str, ...] = ("agentview",),
    image_size: int = 128,
    depth: bool = False,
    segmentation: str | None = None,
    hard_reset: bool = False,
    **kwargs: Any,
):
    """An OffScreenRenderEnv that renders only `cameras` at `image_size` (none at all when empty).

    Rendering is most of a step's cost on a CPU, so the caller asks only for what it uses.
    `segmentation="instance"` adds `{camera}_segmentation_instance`; `depth` adds `{camera}_depth`.

    `hard_reset=False` (the default): `reset()` keeps the compiled model and its render context, where
    LIBERO's own envs rebuild both from the XML at every reset (about 2.2 CPU s a reset here, against
    0.2). The env's `reset()` first puts what a rebuilt model would not carry over back as a new one
    has it, the fixtures' poses and the grippers' last command, so that a reset followed by
    `set_init_state` gives bit-identical states and images to LIBERO's hard reset
    (`tests/test_env_reset.py`).
    """
    prepare_libero_process()

    cams = list(cameras)
    return _env_class()(
        bddl_file_name=task.bddl_path,
        camera_names=cams or ["agentview"],
        use_camera_obs=bool(cams),
        has_renderer=False,
        has_offscreen_renderer=bool(cams) or segmentation is not None,
        camera_heights=image_size,
        camera_widths=image_size,
        camera_depths=depth,
        camera_segmentations=segmentation,
        hard_reset=hard_reset,
        **kwargs,
    )


@functools.cache
def _env_class():
    """LIBERO's ControlEnv with a soft reset that leaves the env as a hard one does (see `make_env`).

    ControlEnv rather than OffScreenRenderEnv: the latter forces an offscreen renderer even when no
    camera is asked for (the scripted expert needs none). Defined on first use: LIBERO is imported
    only inside the process that makes the env.
    """
    from libero.libero.envs.env_wrapper import ControlEnv

    class SoftResetEnv(ControlEnv):
        def reset(self):
            if not self.env.hard_reset:
                # LIBERO places an object that goes in or on a fixture (a bowl in a drawer) at the
                # fixture's placement plus the region site's position in the model as it stands, which
                # is relative only while the fixture is at the origin, unrotated, as a freshly loaded
                # model has it; after a plain soft reset such a bowl starts a metre above the cabinet.
                unplace_fixtures(self)
            obs = super().reset()
            # robosuite keeps a gripper's command across soft resets, and the fingers ramp from it.
            for robot in self.env.robots:
                robot.gripper.current_action = np.zeros(robot.gripper.dof)
            return obs

    return SoftResetEnv
