"""The worker: creates LIBERO envs inside itself and keeps several episodes in flight.

Transport-agnostic: `worker_loop` reads jobs from and writes results to a `Mailbox` (a pipe for local
processes, queues for Ray actors and in-process threads). Messages are plain JSON-able dicts:

- in:  {"type": "job", "job": Job.to_dict()}, {"type": "stop"}
- out: {"type": "ready", "policy": {...}}, {"type": "result", "record": {...}},
       {"type": "progress", "runs": [[task name, trial, policy steps, env steps], ...]} (every
       PROGRESS_EVERY_S, so the record of a job whose worker dies keeps the steps it took),
       {"type": "fatal", "error": str}

Each slot holds one env, reused across the trials of its task; a job goes to a free slot that already
has its task's env when there is one. Episodes advance one env step at a time in turn; one waiting for
a server action is skipped, so no episode waits on another.
"""

from __future__ import annotations

import contextlib
import random
import time
import traceback
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from slotvla.libero.env import TaskSpec, initial_states, make_env
from slotvla.libero.process_setup import prepare_libero_process
from slotvla_eval.config import WorkerConfig
from slotvla_eval.episode import EpisodeRun
from slotvla_eval.jobs import Job, error_record
from slotvla_eval.policies import PolicyDriver, build_driver
from slotvla_eval.video import EpisodeVideo

EnvFactory = Callable[[TaskSpec, tuple[str, ...], int], Any]
PROGRESS_EVERY_S = 1.0


class Mailbox(Protocol):
    """The worker's side of its channel to the scheduler."""

    def recv(self, timeout: float) -> list[dict]: ...
    def send(self, msg: dict) -> None: ...


def default_env_factory(task: TaskSpec, cameras: tuple[str, ...], image_size: int):
    """`make_env` rendering only `cameras` (none: physics only)."""
    return make_env(task, cameras=cameras, image_size=image_size)


@dataclass
class _Slot:
    env: Any = None
    task_key: tuple[str, int] | None = None
    run: EpisodeRun | None = None

    def close_env(self) -> None:
        if self.env is not None:
            with contextlib.suppress(Exception):  # a broken env may fail to close; it is dropped anyway
                self.env.close()
        self.env, self.task_key = None, None


def policy_summary(driver: PolicyDriver) -> dict:
    """What the scheduler reports about the policy: label, cameras, size and, when served, ModelInfo."""
    out: dict[str, Any] = {"label": driver.label, "cameras": list(driver.cameras),
                           "image_size": driver.image_size}
    info = getattr(driver, "info", None)
    if info is not None:
        # slots, slot_filter and slot_carryover tell the paper's ablations apart (`eval-table --layout ablations`)
        for name in ("variant", "visual_tokens_per_step", "gflops_per_step", "gmacs_per_step", "params",
                     "checkpoint_digest", "preset", "object_tokens", "relation_tokens", "slots", "slot_filter",
                     "slot_carryover"):
            if hasattr(info, name):
                value = getattr(info, name)
                out[name] = value if isinstance(value, str | int | float) else str(value)
    return out


def worker_loop(
    cfg: WorkerConfig,
    mailbox: Mailbox,
    worker_id: int,
    env_factory: EnvFactory = default_env_factory,
    own_process: bool = True,
) -> None:
    """Run jobs from `mailbox` until told to stop; every finished episode is sent back as a result."""
    prepare_libero_process()
    try:
        driver = build_driver(cfg.policy, explain=cfg.video_dir is not None)
    except Exception as e:
        mailbox.send({"type": "fatal", "error": f"policy could not start: {type(e).__name__}: {e}"})
        return
    cameras = tuple(driver.cameras)
    if cfg.video_dir is not None and cfg.video_camera not in cameras:
        cameras = (*cameras, cfg.video_camera)
    mailbox.send({"type": "ready", "policy": policy_summary(driver)})

    executor = None
    if driver.remote:  # network calls wait in these threads while the loop steps other episodes
        executor = ThreadPoolExecutor(max_workers=cfg.inflight, thread_name_prefix="act")
    slots = [_Slot() for _ in range(cfg.inflight)]
    backlog: list[Job] = []
    init_cache: dict[tuple[str, int], np.ndarray] = {}

    def fail(job: Job, reason: str) -> None:
        mailbox.send({"type": "result", "record": error_record(job, reason, worker_id)})

    def start(job: Job) -> bool:
        free = [s for s in slots if s.run is None]
        if not free:
            return False
        key = (job.task.suite, job.task.task_id)
        slot = next((s for s in free if s.task_key == key), None)
        slot = slot or next((s for s in free if s.env is None), None) or free[0]
        try:
            if key not in init_cache:
                init_cache[key] = initial_states(job.task)
            states = init_cache[key]
            if job.trial >= len(states):
                fail(job, f"trial {job.trial} needs initial state {job.trial}; "
                     f"{job.task.name} has {len(states)}")
                return True
            if slot.task_key != key:
                slot.close_env()
                slot.env = env_factory(job.task, cameras, driver.image_size)
                slot.task_key = key
        except Exception as e:
            slot.close_env()
            fail(job, f"env creation failed: {type(e).__name__}: {e}")
            return True
        if own_process:
            # In-process policies (the scripted expert) may draw from the global generators.
            random.seed(job.seed)
            np.random.seed(job.seed)
        video = EpisodeVideo(cfg.video_dir, cfg.video_camera) if cfg.video_dir else None
        try:
            slot.run = EpisodeRun(job, slot.env, states[job.trial], driver, executor,
                                  cfg.max_policy_steps, cfg.max_restarts, video)
        except Exception as e:  # reset or set_init_state raised
            slot.close_env()
            fail(job, f"env raised: {type(e).__name__}: {e}")
        return True

    reported = time.monotonic()
    try:
        while True:
            if time.monotonic() - reported >= PROGRESS_EVERY_S:
                reported = time.monotonic()
                runs = [[s.run.job.task.name, s.run.job.trial, s.run.steps, s.run.env_steps]
                        for s in slots if s.run is not None]
                if runs:
                    mailbox.send({"type": "progress", "runs": runs})
            active = [s for s in slots if s.run is not None]
            runnable = any(not s.run.waiting() for s in active)
            startable = bool(backlog) and len(active) < len(slots)
            timeout = 0.0 if runnable or startable else (0.005 if active else 0.2)
            for msg in mailbox.recv(timeout):
                if msg["type"] == "stop":
                    return
                if msg["type"] == "job":
                    backlog.append(Job.from_dict(msg["job"]))
            while backlog and start(backlog[0]):
                backlog.pop(0)
            # One sweep steps every episode once, its action having come back meanwhile (an action that
            # arrives while another episode steps is taken in the same sweep), and then all their
            # requests leave together, so a batching server steps them as one batch: a small model's
            # step costs little more for a few rows than for one (the tiny ORC, one thread: 33 ms CPU
            # for 1 row, 42 for 2, 55 for 4). Sent one per env step instead, the requests of one
            # worker reached the server an env step (a render) apart and were stepped alone.
            stepped: set[int] = set()
            while True:
                more = False
                for i, slot in enumerate(slots):
                    run = slot.run
                    if run is None or i in stepped or not run.advance():
                        continue
                    stepped.add(i)
                    more = True
                    if run.done:
                        record = dict(run.record, worker=worker_id)
                        if run.env_broken:
                            slot.close_env()
                        slot.run = None
                        mailbox.send({"type": "result", "record": record})
                if not more:
                    break
            progressed = bool(stepped)
            for slot in slots:
                if slot.run is not None:
                    slot.run.send()
            if not progressed:
                pending = [s.run.pending for s in slots if s.run is not None and s.run.pending is not None]
                if pending:
                    wait(pending, timeout=0.05, return_when=FIRST_COMPLETED)
    except Exception as e:
        mailbox.send({"type": "fatal", "error": f"worker {worker_id} failed: {type(e).__name__}: {e}\n"
                      + traceback.format_exc(limit=5)})
    finally:
        for slot in slots:
            if slot.run is not None:
                slot.run.abort()
            slot.close_env()
        if executor is not None:
            executor.shutdown(wait=False, cancel_futures=True)
        driver.close()
