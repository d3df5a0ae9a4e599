"""Scripted demonstrations for many tasks at once: one spawn worker per task file, resumable.

Each worker owns one task's HDF5 file (no two processes write one file) and tries initial states in
order until it has `per_task` successful demos or runs out of tries: the suite's fixed states 0, 1,
2, ... (`init_states="fixed"`), or fresh placements 1000, 1001, ... drawn by LIBERO's own samplers
(`"sampled"`, `slotvla.libero.env.sampled_initial_state`), which no evaluation trial starts from.
Every try is recorded, so a re-run skips what is done and the expert's success rate over the first
initial states can be read back from the files (`success_table`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from slotvla.data import demo_file
from slotvla.data.action_noise import ActionNoise
from slotvla.data.pool_events import emit

# Only the arguments of make_env that change the physics; replay builds the same env from these.
ENV_KWARGS: dict = {"controller": "OSC_POSE", "control_freq": 20}


@dataclass(frozen=True)
class DemoJob:
    """One task's share of a `slotvla demos` run."""

    out: str
    suite: str
    task_id: int
    per_task: int
    max_tries: int  # initial states tried at most (the suites have 50 fixed ones)
    init_states: str = "fixed"  # "fixed": the suite's states 0..; "sampled": fresh placements 1000..
    # injected into the executed actions; the clean ones are recorded
    noise: ActionNoise = field(default_factory=ActionNoise)
    first_state: int | None = None  # the first initial state tried (default: 0 fixed, 1000 sampled)


def run_job(job: DemoJob) -> dict:
    """Fill one task's demo file; returns counts for the summary. Runs inside a worker process."""
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import SAMPLED_INIT_BASE, initial_states, make_env, sampled_initial_state, suite_tasks
    from slotvla.libero.expert import ScriptedExpert, UnsupportedTask

    task = suite_tasks(job.suite)[job.task_id]
    path = demo_file.demo_path(job.out, job.suite, task.name)
    done = demo_file.tries(path)
    if job.init_states == "fixed":
        states = initial_states(task)
        first = job.first_state or 0
        candidates = range(first, min(first + job.max_tries, len(states)))
    elif job.init_states == "sampled":
        first = SAMPLED_INIT_BASE if job.first_state is None else job.first_state
        if first < SAMPLED_INIT_BASE:
            raise ValueError(f"first_state is {first}: sampled initial states start at {SAMPLED_INIT_BASE}")
        candidates = range(first, first + job.max_tries)
    else:
        raise ValueError(f"init_states is {job.init_states!r}, expected 'fixed' or 'sampled'")
    todo = [i for i in candidates if i not in done]
    successes = sum(ok for ok, _ in done.values())
    result = {"task": task.name, "suite": job.suite, "new_tries": 0, "new_demos": 0, "seconds": 0.0}
    if successes >= job.per_task or not todo:
        emit(("skip", task.name, job.per_task))
        return result
    # No hard reset: rebuilding the MuJoCo model on every reset costs a third of an episode, and
    # set_init_state overwrites the whole simulator state (all but the fixtures' poses, see
    # sampled_initial_state).
    cpu_mark = time.process_time()  # this worker's CPU seconds: the env's creation counts in the first try
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        expert = ScriptedExpert.for_task(task, env)
    except UnsupportedTask as e:
        env.close()
        emit(("skip", task.name, job.per_task))
        return result | {"unsupported": str(e)}
    demo_file.init_file(path, task, ENV_KWARGS, job.noise.as_dict() if job.noise.active else None)
    start = time.perf_counter()
    for i in todo:
        if successes >= job.per_task:
            break
        try:
            fixed = job.init_states == "fixed"
            state = states[i] if fixed else sampled_initial_state(env, i)
            episode = record_episode(env, expert, task, state, i, reset=fixed, noise=job.noise)
        except UnsupportedTask as e:  # a plan step (e.g. a drawer) the expert cannot script yet
            result["unsupported"] = str(e)
            break
        cpu_now = time.process_time()
        demo_file.append_episode(path, episode, cpu_now - cpu_mark)
        cpu_mark = cpu_now
        successes += episode.success
        result["new_tries"] += 1
        result["new_demos"] += int(episode.success)
        emit(("try", task.name, bool(episode.success)))
    result["seconds"] = time.perf_counter() - start
    env.close()
    emit(("end", task.name, job.per_task))
    return result


def success_table(root: str | Path, first: int = 20) -> list[dict]:
    """Per task file under root: the expert's success over the first `first` initial states it tried
    (0..first-1 for fixed states, 1000.. for sampled ones), and demo counts."""
    rows = []
    for path in sorted(Path(root).glob("*/*_demo.hdf5")):
        record = demo_file.tries(path)
        head = {i: record[i] for i in sorted(record)[:first]}
        ok = [v for v in head.values() if v[0]]
        rows.append(
            {
                "suite": path.parent.name,
                "task": path.name.removesuffix("_demo.hdf5"),
                "tried": len(head),
                "succeeded": len(ok),
                "rate": (len(ok) / len(head)) if head else None,
                "mean_steps": (sum(s for _, s in ok) / len(ok)) if ok else None,
                "demos": sum(v[0] for v in record.values()),
            }
        )
    return rows


def write_table(rows: list[dict], path: Path) -> None:
    """The success table as JSON, for the README and for later sessions."""
    path.write_text(json.dumps(rows, indent=1) + "\n")
