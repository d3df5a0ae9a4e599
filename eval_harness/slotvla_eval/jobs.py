"""Episodes to run: one job per (task, trial), each with its own reproducible seed."""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass

from slotvla.libero.env import TaskSpec


@dataclass(frozen=True)
class Job:
    """One episode to run: task, trial (= index of the suite's initial state), seed, attempt number."""

    task: TaskSpec
    task_num: int  # 1-based number in the paper's table (tasks sorted alphabetically)
    trial: int
    seed: int
    attempt: int = 0  # 0 first try, 1 the one retry after an error
    run: str = ""  # names the run's server episodes (see `episode_id`); "" lets the server choose

    def episode_id(self, attempt: int | None = None) -> str | None:
        """The server episode id of this job's `attempt` (default: its own), the same in every worker
        and after a resume, so whoever inherits the job can end what an earlier attempt left open."""
        if not self.run:
            return None
        n = self.attempt if attempt is None else attempt
        return f"eval-{self.run}-{self.task.suite}-{self.task.task_id}-{self.trial}-{n}"

    @property
    def key(self) -> tuple[str, int]:
        """What identifies an episode across runs and retries."""
        return (self.task.name, self.trial)

    def to_dict(self) -> dict:
        """Plain JSON-able form, as sent to workers."""
        return {"task": asdict(self.task), "task_num": self.task_num, "trial": self.trial,
                "seed": self.seed, "attempt": self.attempt, "run": self.run}

    @classmethod
    def from_dict(cls, raw: dict) -> Job:
        """Inverse of `to_dict`."""
        return cls(TaskSpec(**raw["task"]), raw["task_num"], raw["trial"], raw["seed"], raw["attempt"],
                   raw.get("run", ""))


def episode_seed(base_seed: int, suite: str, task_name: str, trial: int) -> int:
    """A seed that depends only on the run's seed and the episode, never on scheduling or workers."""
    return zlib.crc32(f"{base_seed}:{suite}:{task_name}:{trial}".encode()) & 0x7FFFFFFF


def plan_jobs(tasks: list[TaskSpec], task_nums: list[int], trials: int, base_seed: int) -> list[Job]:
    """All episodes of a run in table order: every trial of task 1, then task 2, ..."""
    return [
        Job(task, num, trial, episode_seed(base_seed, task.suite, task.name, trial))
        for task, num in zip(tasks, task_nums, strict=True)
        for trial in range(trials)
    ]


def error_record(job: Job, reason: str, worker: int, steps: int = 0, env_steps: int = 0) -> dict:
    """The record of an episode that ended in error before or while stepping (same keys as any other);
    `steps` and `env_steps` are those last reported (a crashed worker's progress messages)."""
    return {"suite": job.task.suite, "task": job.task.name, "task_num": job.task_num,
            "task_id": job.task.task_id, "trial": job.trial, "seed": job.seed, "attempt": job.attempt,
            "success": False, "steps": steps, "env_steps": env_steps, "wall_s": 0.0,
            "policy_latency_ms": {"p50": None, "p99": None}, "visual_tokens_per_step": None, "mean_batch_size": None,
            "restarted": 0, "error": reason, "latency_steps_ms": [], "worker": worker}
