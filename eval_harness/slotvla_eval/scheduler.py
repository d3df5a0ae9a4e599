"""The scheduler: hands jobs to workers as their slots free up, retries errors once, replaces dead workers.

Jobs go to a worker one slot at a time (never more in flight than it has slots), preferring the task
that the freed slot just ran, so its env is reused across that task's trials. A slot that starts fresh
takes the task no other slot is on that has most episodes left.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace

from slotvla_eval.jobs import Job, error_record

TaskKey = tuple[str, int]


def _task_key(job: Job) -> TaskKey:
    return (job.task.suite, job.task.task_id)


class RunAborted(RuntimeError):
    """The run cannot go on (the policy cannot start, or workers keep dying)."""


class Scheduler:
    """Runs `jobs` on `n_workers` handles made by `make_worker(worker_id)`; `on_record` sees every record."""

    def __init__(self, make_worker: Callable[[int], object], n_workers: int, slots_per_worker: int,
                 jobs: list[Job], on_record: Callable[[dict, bool], None], max_attempts: int = 2,
                 max_worker_restarts: int | None = None):
        self.make_worker = make_worker
        self.n_workers = n_workers
        self.slots = slots_per_worker
        self.on_record = on_record
        self.max_attempts = max_attempts
        self.restarts_left = max_worker_restarts if max_worker_restarts is not None else 2 * n_workers
        self.pending: dict[TaskKey, deque[Job]] = {}
        for job in jobs:
            self.pending.setdefault(_task_key(job), deque()).append(job)
        self.inflight: dict[int, dict[tuple[str, int], Job]] = {}
        # (policy steps, env steps) last reported per job in flight, for the record if its worker dies
        self.progress: dict[tuple[str, int], tuple[int, int]] = {}
        self.workers: dict[int, object] = {}
        self.ready: dict[int, bool] = {}
        self.policy: dict | None = None
        self._next_id = 0

    # -- job choice

    def _running_tasks(self) -> set[TaskKey]:
        return {_task_key(j) for jobs in self.inflight.values() for j in jobs.values()}

    def _take(self, prefer: TaskKey | None) -> Job | None:
        if prefer is not None and self.pending.get(prefer):
            return self.pending[prefer].popleft()
        left = {k: q for k, q in self.pending.items() if q}
        if not left:
            return None
        busy = self._running_tasks()
        free = {k: q for k, q in left.items() if k not in busy} or left
        key = max(free, key=lambda k: len(free[k]))  # ties: the earliest task in table order
        return free[key].popleft()

    def _fill(self, wid: int, prefer: TaskKey | None = None) -> None:
        while len(self.inflight[wid]) < self.slots:
            job = self._take(prefer)
            prefer = None
            if job is None:
                return
            self.inflight[wid][job.key] = job
            self.workers[wid].send({"type": "job", "job": job.to_dict()})

    # -- workers

    def _start_worker(self) -> int:
        wid = self._next_id
        self._next_id += 1
        self.workers[wid] = self.make_worker(wid)
        self.inflight[wid] = {}
        self.ready[wid] = False
        self._fill(wid)
        return wid

    def _requeue_or_finish(self, job: Job, record: dict) -> None:
        if record.get("error") is not None and job.attempt + 1 < self.max_attempts:
            self.pending.setdefault(_task_key(job), deque()).appendleft(replace(job, attempt=job.attempt + 1))
            self.on_record(record, False)
        else:
            self.on_record(record, True)

    def _worker_died(self, wid: int, reason: str) -> None:
        worker = self.workers.pop(wid)
        jobs = self.inflight.pop(wid)
        was_ready = self.ready.pop(wid)
        with contextlib.suppress(Exception):
            worker.stop()
        if not was_ready and "policy could not start" in reason:
            raise RunAborted(reason)
        for job in jobs.values():
            steps, env_steps = self.progress.pop(job.key, (0, 0))
            self._requeue_or_finish(job, error_record(job, f"worker crashed: {reason}", wid, steps, env_steps))
        if self.restarts_left <= 0:
            raise RunAborted(f"workers keep dying, last: {reason}")
        self.restarts_left -= 1
        if any(self.pending.values()):
            self._start_worker()

    def run(self) -> None:
        """Until every job has a final record."""
        try:
            for _ in range(self.n_workers):
                self._start_worker()
            while any(self.inflight.values()) or any(self.pending.values()):
                got = False
                for wid in list(self.workers):
                    worker = self.workers[wid]
                    for msg in worker.poll():
                        got = True
                        if msg["type"] == "ready":
                            self.ready[wid] = True
                            self.policy = self.policy or msg["policy"]
                        elif msg["type"] == "progress":
                            for task, trial, steps, env_steps in msg["runs"]:
                                if (task, trial) in self.inflight[wid]:
                                    self.progress[(task, trial)] = (steps, env_steps)
                        elif msg["type"] == "result":
                            rec = msg["record"]
                            self.progress.pop((rec["task"], rec["trial"]), None)
                            job = self.inflight[wid].pop((rec["task"], rec["trial"]))
                            self._requeue_or_finish(job, rec)
                            self._fill(wid, prefer=_task_key(job))
                        elif msg["type"] == "fatal":
                            self._worker_died(wid, msg["error"])
                            break
                    else:
                        reason = worker.dead()
                        if reason is not None:
                            self._worker_died(wid, reason)
                            got = True
                # A worker left idle by a retry queued elsewhere picks work up again.
                for wid in list(self.workers):
                    if self.ready.get(wid) and len(self.inflight[wid]) < self.slots:
                        self._fill(wid)
                if not got:
                    time.sleep(0.01)
        finally:
            for worker in self.workers.values():
                with contextlib.suppress(Exception):
                    worker.stop()

