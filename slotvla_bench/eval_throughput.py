"""The two throughput benchmarks of the evaluator behind `slotvla eval-bench`: rendering only what the
policy needs, and a served policy against the simulator-only limit. Rates are steady-state env steps per second.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from slotvla.cpu_time import pid_cpu_s
from slotvla.libero.protocol import DUMMY_ACTION


def _env_steps_per_s(make_env_fn, init_state: np.ndarray, steps: int, warmup: int = 10) -> tuple[float, float]:
    """(steps per wall second, steps per CPU second of this process, render threads included)."""
    env = make_env_fn()
    try:
        env.reset()
        env.set_init_state(init_state)
        action = np.asarray(DUMMY_ACTION, dtype=np.float64)
        for _ in range(warmup):
            env.step(action)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            env.step(action)
        return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0)
    finally:
        env.close()


def camera_bench(suite: str, task_num: int, cameras: tuple[str, ...], image_size: int,
                 steps: int = 100, repeats: int = 2) -> dict:
    """One process: env steps/s rendering only `cameras` against LIBERO's default two-camera env.

    The two are measured alternately, `repeats` times each, and the best of each is kept, so that a
    neighbour's burst of CPU use on this shared machine hurts neither side more than the other. Steps
    per CPU second (this process's CPU time) are given too: they hardly depend on such neighbours.
    """
    from slotvla.libero.env import initial_states, make_env, parse_task_list
    from slotvla.libero.process_setup import prepare_libero_process

    prepare_libero_process()
    from libero.libero.envs import OffScreenRenderEnv

    task = parse_task_list(suite, str(task_num))[0]
    init = initial_states(task)[0]
    mine, default = [], []
    for _ in range(repeats):
        mine.append(_env_steps_per_s(lambda: make_env(task, cameras=cameras, image_size=image_size),
                                     init, steps))
        # LIBERO's own default: agentview + robot0_eye_in_hand at 128x128.
        default.append(_env_steps_per_s(lambda: OffScreenRenderEnv(bddl_file_name=task.bddl_path),
                                        init, steps))
    wall_mine, wall_default = max(w for w, _ in mine), max(w for w, _ in default)
    cpu_mine, cpu_default = max(c for _, c in mine), max(c for _, c in default)
    return {
        "task": task.name, "steps": steps, "repeats": repeats,
        "policy_cameras": list(cameras), "image_size": image_size,
        "policy_env_steps_per_s": round(wall_mine, 2),
        "default_cameras": ["agentview", "robot0_eye_in_hand"], "default_image_size": 128,
        "default_env_steps_per_s": round(wall_default, 2),
        "ratio": round(wall_mine / wall_default, 3),
        "policy_env_steps_per_cpu_s": round(cpu_mine, 2),
        "default_env_steps_per_cpu_s": round(cpu_default, 2),
        "ratio_cpu": round(cpu_mine / cpu_default, 3),
        "each_run_env_steps_per_s": {"policy": [round(w, 2) for w, _ in mine],
                                     "default": [round(w, 2) for w, _ in default]},
        "goal": 1.4,
    }


def steady_rate(records: list[dict], skip_first: int = 0) -> float:
    """Env steps/s while every worker was busy with warm envs.

    The window runs from the latest, over workers, start of a worker's episode number `skip_first + 1`
    (its first `skip_first` episodes overlap the creation of its envs) to the earliest, over workers,
    end of a worker's last episode (the ragged tail); each episode's env steps count in proportion to
    its overlap with the window. Env creation and the tail are thus left out alike for every policy.
    """
    by_worker: dict[int, list[dict]] = {}
    for r in records:
        by_worker.setdefault(r["worker"], []).append(r)
    starts = [sorted(x["started_at"] for x in rs) for rs in by_worker.values()]
    if any(len(s) <= skip_first for s in starts):
        raise ValueError("benchmark too short: a worker ran no episode after its warm-up; raise --trials")
    t0 = max(s[skip_first] for s in starts)
    t1 = min(max(r["ended_at"] for r in rs) for rs in by_worker.values())
    if t1 <= t0:
        raise ValueError("benchmark too short: no window in which all workers ran; raise --trials")
    steps = 0.0
    for r in records:
        a, b = r["started_at"], r["ended_at"]
        overlap = max(0.0, min(b, t1) - max(a, t0))
        if b > a:
            steps += r["env_steps"] * overlap / (b - a)
    return steps / (t1 - t0)


def throughput_bench(target: str, suite: str, tasks: str, trials: int, max_steps: int, workers: int,
                     inflight: int, repeats: int = 1, deadline_s: float = 10.0,
                     server_pid: int | None = None) -> dict:
    """Env steps/s of `workers` workers with the served policy at `target`, against the same workers
    with the zero action in-process rendering the same cameras (the simulator-only limit).

    The two runs alternate `repeats` times and the best of each is kept, as in `camera_bench`. With
    `server_pid` (a server on this machine), each served run also reports the server's CPU ms per
    policy step, all its threads: what serving takes from the simulators' cores. It is read over the
    whole run (the workers' start and env creation included, while the server idles) and divided by the
    policy steps of the records (a restarted episode counts its last attempt): an upper bound.
    """
    from slotvla_client import PolicyClient
    from slotvla_eval.config import EvalConfig, PolicyConfig, WorkerConfig
    from slotvla_eval.results import read_jsonl
    from slotvla_eval.runner import run_eval

    client = PolicyClient(target, timeout_s=deadline_s)
    info = client.model_info()
    client.close()
    cameras, size = tuple(info.cameras), int(info.image_size)
    policies = {"zero": PolicyConfig(kind="zero", cameras=cameras, image_size=size),
                "served": PolicyConfig(kind="served", target=target, deadline_s=deadline_s)}
    out: dict = {"workers": workers, "inflight": inflight, "suite": suite, "tasks": tasks, "trials": trials,
                 "max_policy_steps": max_steps, "repeats": repeats, "cameras": list(cameras), "image_size": size}
    rates: dict[str, list[float]] = {}
    cpu_ms: list[float] = []
    for _ in range(repeats):
        for name, policy in policies.items():
            cpu_before = pid_cpu_s(server_pid) if server_pid is not None and name == "served" else None
            with tempfile.TemporaryDirectory(prefix=f"slotvla-bench-{name}-") as d:
                wcfg = WorkerConfig(policy=policy, inflight=inflight, max_policy_steps=max_steps)
                cfg = EvalConfig(suite=suite, tasks=tasks, trials=trials, workers=workers, out=d,
                                 worker=wcfg, progress=False)
                summary = run_eval(cfg, write_plots_files=False)
                records = read_jsonl(Path(d) / "episodes.jsonl")
            cpu_after = pid_cpu_s(server_pid) if cpu_before is not None else None
            rate = round(steady_rate(records, skip_first=inflight), 2)
            o = summary["overall"]
            rates.setdefault(name, []).append(rate)
            server_ms = None
            if cpu_before is not None and cpu_after is not None:
                policy_steps = sum(r["steps"] for r in records)
                server_ms = round((cpu_after - cpu_before) / max(1, policy_steps) * 1e3, 2)
                cpu_ms.append(server_ms)
            if name not in out or rate > out[name]["env_steps_per_s"]:
                out[name] = {"env_steps_per_s": rate, "errors": o["errors"], "episodes": o["episodes"],
                             "policy_latency_ms": o["policy_latency_ms"],
                             "visual_tokens_per_step": o["visual_tokens_per_step"],
                             "mean_batch_size": o.get("mean_batch_size")}
                if server_ms is not None:
                    out[name]["server_cpu_ms_per_policy_step"] = server_ms
            out[name]["each_run_env_steps_per_s"] = rates[name]
            if name == "served" and cpu_ms:
                out[name]["each_run_server_cpu_ms_per_policy_step"] = cpu_ms
    out["ratio"] = round(out["served"]["env_steps_per_s"] / out["zero"]["env_steps_per_s"], 3)
    out["goal"] = 0.85
    return out
