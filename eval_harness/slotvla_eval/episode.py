"""One episode of the LIBERO protocol as a small state machine the worker advances one env step at a time.

Protocol (DESIGN.md): trial i starts from the suite's initial state i, 10 settle steps send the dummy
action, then at most the suite's limit of policy steps; success is the env's `done`. Advancing in
single steps lets one worker interleave several episodes: while one waits for a server action, the
others step, and each starts and ends on its own.
"""

from __future__ import annotations

import hashlib
import time
from concurrent.futures import Executor, Future
from typing import Any

import numpy as np

from slotvla.libero.protocol import DUMMY_ACTION, MAX_POLICY_STEPS, SETTLE_STEPS
from slotvla_eval.jobs import Job
from slotvla_eval.policies import ActOutcome, EpisodePolicy, PolicyDriver, SessionLost
from slotvla_eval.video import EpisodeVideo


class EnvFailure(Exception):
    """The simulator raised; the env that did is not reused."""


def _percentile(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


class EpisodeRun:
    """Runs `job` on `env` with `driver`; call `advance()` until `done`, then read `record`."""

    def __init__(
        self,
        job: Job,
        env: Any,
        init_state: np.ndarray,
        driver: PolicyDriver,
        executor: Executor | None,
        max_policy_steps: int | None = None,
        max_restarts: int = 3,
        video: EpisodeVideo | None = None,
    ):
        self.job, self.env, self.init_state, self.driver = job, env, init_state, driver
        self.executor = executor if driver.remote else None
        self.limit = max_policy_steps or MAX_POLICY_STEPS[job.task.suite]
        self.max_restarts = max_restarts
        self.video = video
        self.t0 = time.perf_counter()
        self.started_at = time.time()
        self.restarted = 0
        self.env_steps = 0  # every env step, settle steps and restarts included
        self.done = False
        self.record: dict | None = None
        self.env_broken = False
        self._begin()

    # -- phases

    def _begin(self) -> None:
        self.policy: EpisodePolicy | None = None
        self.unsent = False  # a remote request asked for and not yet sent (`send`)
        self.pending: Future | None = None
        self.ready: ActOutcome | None = None
        self.steps = 0  # policy steps of the current attempt
        self.settled = 0
        self.latencies: list[float] = []
        self.tokens: list[int] = []
        self.batch_sizes: list[int] = []
        self.actions = hashlib.sha256()  # of every action sent to the env, to compare runs exactly
        self.obs = self._env_call(lambda: (self.env.reset(), self.env.set_init_state(self.init_state))[1])
        if self.video is not None:
            self.video.restart()
            self.video.add(self.obs)

    def _env_call(self, fn):
        try:
            return fn()
        except Exception as e:
            raise EnvFailure(f"{type(e).__name__}: {e}") from e

    def _env_step(self, action: np.ndarray) -> bool:
        obs, _reward, done, _info = self._env_call(lambda: self.env.step(action))
        self.obs = obs
        self.env_steps += 1
        return bool(done)

    def _request(self) -> None:
        """Ask the policy for the next action: right now if in-process, else at the next `send()`."""
        if self.executor is not None:
            self.unsent = True
        else:
            self.ready = self.policy.act(self.obs)

    def send(self) -> None:
        """Send the request the last step asked for, if any, to the thread pool (remote policies)."""
        if self.unsent and not self.done:
            self.unsent = False
            self.pending = self.executor.submit(self.policy.act, self.obs)

    def waiting(self) -> bool:
        """True while the episode waits for an action not yet sent or still in flight."""
        return self.unsent or (self.pending is not None and not self.pending.done())

    def advance(self) -> bool:
        """Do at most one env step; False when nothing could be done (waiting for an action)."""
        if self.done or self.waiting():
            return False
        try:
            self._advance()
        except EnvFailure as e:
            self.env_broken = True
            self._finish(False, error=f"env raised: {e}")
        except SessionLost as e:
            self._close_policy()
            if self.restarted >= self.max_restarts:
                self._finish(False, error=f"server lost the episode {self.restarted + 1} times: {e}")
            else:
                self.restarted += 1
                try:
                    self._begin()
                except EnvFailure as e2:
                    self.env_broken = True
                    self._finish(False, error=f"env raised: {e2}")
        except Exception as e:
            self._finish(False, error=f"policy failed: {type(e).__name__}: {_describe(e)}")
        return True

    def _advance(self) -> None:
        if self.settled < SETTLE_STEPS:
            self._env_step(np.asarray(DUMMY_ACTION, dtype=np.float64))
            self.settled += 1
            if self.video is not None:
                self.video.add(self.obs)
            if self.settled == SETTLE_STEPS:
                self.policy = self.driver.start(self.job, self.env, self.obs)
                self._request()
            return
        if self.pending is not None:
            outcome, self.pending = self.pending.result(), None  # raises what the call raised
        else:
            outcome, self.ready = self.ready, None
        self.latencies.append(outcome.latency_ms)
        if outcome.visual_tokens is not None:
            self.tokens.append(outcome.visual_tokens)
        if outcome.batch_size is not None:
            self.batch_sizes.append(outcome.batch_size)
        if self.video is not None:
            self.video.mark(outcome.kept_boxes)
        self.actions.update(np.asarray(outcome.values, dtype=np.float32).tobytes())
        success = self._env_step(outcome.values.astype(np.float64))
        self.steps += 1
        if self.video is not None:
            self.video.add(self.obs)
        if success or self.steps >= self.limit:
            self._finish(success)
        else:
            self._request()

    def abort(self) -> None:
        """Stop without a record (the worker is shutting down): cancel the call, end the session."""
        self._close_policy()

    def _close_policy(self) -> None:
        self.unsent = False
        if self.pending is not None:
            self.pending.cancel()
            self.pending = None
        if self.policy is not None:
            self.policy.close()
            self.policy = None

    def _finish(self, success: bool, error: str | None = None) -> None:
        self._close_policy()
        job = self.job
        self.done = True
        self.record = {
            "suite": job.task.suite,
            "task": job.task.name,
            "task_num": job.task_num,
            "task_id": job.task.task_id,
            "trial": job.trial,
            "seed": job.seed,
            "attempt": job.attempt,
            "success": bool(success) and error is None,
            "steps": self.steps,
            "env_steps": self.env_steps,
            "wall_s": round(time.perf_counter() - self.t0, 3),
            # epoch seconds; benchmarks measure steady-state rates from these
            "started_at": round(self.started_at, 3),
            "ended_at": round(time.time(), 3),
            "policy_latency_ms": {"p50": _percentile(self.latencies, 50),
                                  "p99": _percentile(self.latencies, 99)},
            "visual_tokens_per_step": round(float(np.mean(self.tokens)), 3) if self.tokens else None,
            # episodes per server model step that answered this one's steps (served policies)
            "mean_batch_size": round(float(np.mean(self.batch_sizes)), 3) if self.batch_sizes else None,
            "restarted": self.restarted,
            "actions_sha256": self.actions.hexdigest()[:16],
            "error": error,
            # per-step latencies, so that run-wide percentiles and the histogram are exact
            "latency_steps_ms": [round(x, 2) for x in self.latencies],
        }
        if self.video is not None and error is None:
            self.record["video"] = self.video.write(job, success)


def _describe(e: Exception) -> str:
    code = getattr(e, "code", None)
    details = getattr(e, "details", None)
    if code is not None and not callable(code):
        return f"{getattr(code, 'name', code)}: {details() if callable(details) else details}"
    return str(e)
