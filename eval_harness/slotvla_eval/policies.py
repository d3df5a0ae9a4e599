"""The policies an episode can run, behind one small interface the worker drives.

A `PolicyDriver` lives in one worker for the whole run (for a served policy it holds the gRPC channel,
made inside the worker because gRPC does not survive a fork); `start` gives one episode's
`EpisodePolicy`. `remote` drivers are called from a thread pool so that the worker steps its other
episodes while a call waits on the network; in-process ones are called inline.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from slotvla.libero.images import upright
from slotvla.libero.proprio import proprio_from_obs
from slotvla.libero.protocol import DUMMY_ACTION
from slotvla_eval.config import PolicyConfig
from slotvla_eval.jobs import Job


class SessionLost(Exception):
    """The server no longer knows the episode (NOT_FOUND, e.g. after a restart): restart it."""


@dataclass(frozen=True)
class ActOutcome:
    """One action and what it cost."""

    values: np.ndarray  # (7,) float, env units
    latency_ms: float  # wall time of the call as the worker saw it (network included)
    visual_tokens: int | None = None  # visual tokens the model used for this step (served only)
    kept_boxes: np.ndarray | None = None  # (N_S, 4) cx, cy, w, h in [0, 1] of the upright image
    batch_size: int | None = None  # episodes in the server's model step that made it (served only)


class EpisodePolicy:
    """One episode's policy: `act(obs)` after the settle steps, then `close()`."""

    def act(self, obs: dict[str, np.ndarray]) -> ActOutcome:
        raise NotImplementedError

    def close(self) -> None:
        """Release what the episode holds (its server session)."""


class PolicyDriver:
    """Per-worker factory of episode policies, and what they need rendered."""

    cameras: tuple[str, ...] = ()
    image_size: int = 128
    remote: bool = False
    label: str = ""

    def start(self, job: Job, env: Any, obs: dict[str, np.ndarray]) -> EpisodePolicy:
        raise NotImplementedError

    def close(self) -> None:
        """Release per-worker resources (channels)."""


# ---------------------------------------------------------------- zero action (simulator-only limit)


class _ZeroEpisode(EpisodePolicy):
    def __init__(self, cameras: tuple[str, ...]):
        self.cameras = cameras

    def act(self, obs):
        t0 = time.perf_counter()
        # Build the same inputs a served policy would be sent, so the comparison isolates the policy.
        for cam in self.cameras:
            upright(obs[f"{cam}_image"])
        proprio_from_obs(obs)
        values = np.asarray(DUMMY_ACTION, dtype=np.float32)
        return ActOutcome(values, (time.perf_counter() - t0) * 1e3)


class ZeroDriver(PolicyDriver):
    """The dummy action every step, rendering the cameras a real policy would ask for."""

    def __init__(self, cfg: PolicyConfig):
        self.cameras = tuple(cfg.cameras)
        self.image_size = cfg.image_size
        self.label = "zero action"

    def start(self, job, env, obs):
        return _ZeroEpisode(self.cameras)


# ---------------------------------------------------------------- scripted expert (privileged state)


class _ScriptedEpisode(EpisodePolicy):
    def __init__(self, expert):
        self.expert = expert

    def act(self, obs):
        t0 = time.perf_counter()
        values = np.asarray(self.expert.act(obs), dtype=np.float32)
        return ActOutcome(values, (time.perf_counter() - t0) * 1e3)


class ScriptedDriver(PolicyDriver):
    """`slotvla.libero.expert.ScriptedExpert`, run inside the worker; it needs no camera."""

    def __init__(self, cfg: PolicyConfig):
        from slotvla.libero.expert import ScriptedExpert

        self._expert_cls = ScriptedExpert
        self.cameras = tuple(getattr(ScriptedExpert, "cameras", ()))
        self.image_size = cfg.image_size
        self.label = "scripted expert"

    def start(self, job, env, obs):
        expert = self._expert_cls.for_task(job.task, env)
        expert.reset(obs)
        return _ScriptedEpisode(expert)


# ---------------------------------------------------------------- served policy (gRPC)


class _ServedEpisode(EpisodePolicy):
    def __init__(self, driver: ServedDriver, job: Job):
        self.driver = driver
        self.stack = contextlib.ExitStack()
        episode_id = job.episode_id()
        # What an earlier attempt of this job left open (its worker was killed, or the whole run was
        # and is being resumed) would hold a place on the server until the idle TTL: end it first.
        # The server answers NOT_FOUND for ids that are not live, and only this run names them.
        if episode_id is not None:
            for attempt in sorted({job.attempt, max(0, job.attempt - 1)}):
                driver.retrying(lambda a=attempt: driver.client.end_episode(job.episode_id(a)))
        self.episode = self.stack.enter_context(
            driver.retrying(lambda: driver.client.start_episode(job.task.instruction, seed=job.seed,
                                                                episode_id=episode_id))
        )

    def act(self, obs):
        d = self.driver
        images = {cam: upright(obs[f"{cam}_image"]) for cam in d.cameras}
        proprio = proprio_from_obs(obs)
        give_up = time.monotonic() + d.cfg.server_wait_s
        t0 = time.perf_counter()
        while True:
            try:
                r = self.episode.act(images, proprio, explain=d.explain)
                break
            except d.PolicyError as e:
                name = getattr(e.code, "name", str(e.code))
                if name == "NOT_FOUND":
                    raise SessionLost(e.details) from e
                # A retry of the step just sent is safe: the server answers it from its cache.
                if name in ("UNAVAILABLE", "DEADLINE_EXCEEDED") and time.monotonic() < give_up:
                    time.sleep(0.5)
                    continue
                raise
        latency = (time.perf_counter() - t0) * 1e3
        tokens = r.tokens or {}
        visual = int(tokens.get("total", 0)) - int(tokens.get("language", 0)) if tokens else None
        boxes = None
        if r.explanation is not None:
            ex = r.explanation
            boxes = np.asarray(ex.boxes, dtype=np.float32)[np.asarray(ex.kept, dtype=np.int64)]
        return ActOutcome(np.asarray(r.values, dtype=np.float32), latency, visual, boxes, batch_size=r.batch_size)

    def close(self):
        with contextlib.suppress(Exception):  # the server may be gone; the session then is too
            self.stack.close()


class ServedDriver(PolicyDriver):
    """A policy served over gRPC through `slotvla_client`; cameras and size come from ModelInfo."""

    remote = True

    def __init__(self, cfg: PolicyConfig, explain: bool = False):
        from slotvla_client import PolicyClient, PolicyError

        self.cfg = cfg
        self.PolicyError = PolicyError
        self.explain = explain
        self.client = PolicyClient(cfg.target, token=cfg.token, timeout_s=cfg.deadline_s)
        info = self._model_info(cfg.server_wait_s)
        self.cameras = tuple(info.cameras)
        self.image_size = int(info.image_size)
        self.label = cfg.label or f"{info.variant} ({cfg.target})"
        self.info = info

    def _model_info(self, wait_s: float):
        return self.retrying(self.client.model_info, wait_s)

    def retrying(self, call, wait_s: float | None = None):
        """`call()`, tried again while the server is UNAVAILABLE (restarting), for up to `wait_s`
        (default cfg.server_wait_s)."""
        give_up = time.monotonic() + (self.cfg.server_wait_s if wait_s is None else wait_s)
        while True:
            try:
                return call()
            except self.PolicyError as e:
                if getattr(e.code, "name", "") != "UNAVAILABLE" or time.monotonic() > give_up:
                    raise
                time.sleep(0.5)

    def start(self, job, env, obs):
        return _ServedEpisode(self, job)

    def close(self):
        self.client.close()


def build_driver(cfg: PolicyConfig, explain: bool = False) -> PolicyDriver:
    """The driver for `cfg.kind`; call inside the worker process."""
    if cfg.kind == "zero":
        return ZeroDriver(cfg)
    if cfg.kind == "scripted":
        return ScriptedDriver(cfg)
    return ServedDriver(cfg, explain=explain)
