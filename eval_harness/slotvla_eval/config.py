"""What one evaluation run is: frozen configs, parsed only at the entry point, sent to workers as JSON."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

POLICY_KINDS = ("served", "scripted", "zero")

# Episodes a worker keeps in flight by default. A worker sends a sweep's requests together, so its
# episodes are one batch on the server: four rows cost the tiny ORC 10.7 ms of server CPU per policy
# step against 16.0 for two, and `slotvla eval-bench` went from 0.81x to 0.87x of the zero action's
# env steps/s (docs/evaluation.md#throughput).
DEFAULT_INFLIGHT = 4
ENV_MEMORY_GB = 1.0  # resident memory one LIBERO env with a camera adds to its worker (measured 0.9 GB)


def default_inflight(workers: int, requested: int | None = None, meminfo: Path = Path("/proc/meminfo")) -> int:
    """Episodes in flight per worker: `requested` (`--inflight`) if given, else DEFAULT_INFLIGHT, fewer
    where this machine's available memory would not hold `workers` x that many envs with a quarter of it
    to spare; at least one. Where the memory cannot be read (not Linux), DEFAULT_INFLIGHT. Ray actors on
    other nodes are sized by this machine's figure."""
    if requested is not None:
        return requested
    try:
        fields = dict(line.split(":", 1) for line in meminfo.read_text().splitlines() if ":" in line)
        available_gb = int(fields["MemAvailable"].split()[0]) / 2**20  # kB
    except (OSError, KeyError, ValueError):
        return DEFAULT_INFLIGHT
    fits = int(0.75 * available_gb / (max(1, workers) * ENV_MEMORY_GB))
    return max(1, min(DEFAULT_INFLIGHT, fits))


@dataclass(frozen=True)
class PolicyConfig:
    """Which policy acts and what it needs from the env.

    `kind`: "served" (a gRPC server at `target`), "scripted" (the privileged-state expert) or "zero"
    (the dummy action, in-process: the simulator-only limit). For "zero", `cameras` and `image_size`
    say what the env renders, so that it costs the same as the policy it stands in for; "served" takes
    both from the server's ModelInfo.
    """

    kind: str = "served"
    target: str = ""
    token: str | None = None
    deadline_s: float = 10.0  # per Act call
    server_wait_s: float = 30.0  # how long an UNAVAILABLE server is retried before the episode fails
    cameras: tuple[str, ...] = ()
    image_size: int = 128
    label: str = ""  # how the summary names a served policy; "": its variant and target

    def __post_init__(self) -> None:
        if self.kind not in POLICY_KINDS:
            raise ValueError(f"policy kind {self.kind!r}: expected one of {', '.join(POLICY_KINDS)}")
        if self.kind == "served" and not self.target:
            raise ValueError("a served policy needs target HOST:PORT (--target)")
        if self.deadline_s <= 0:
            raise ValueError(f"deadline_s is {self.deadline_s}, expected > 0 seconds")
        if self.image_size <= 0:
            raise ValueError(f"image_size is {self.image_size}, expected a positive pixel count")


@dataclass(frozen=True)
class WorkerConfig:
    """Everything a worker needs, identical for local processes and Ray actors."""

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    inflight: int = DEFAULT_INFLIGHT  # episodes a worker keeps going at once (each with its own env)
    video_dir: str | None = None  # one MP4 per episode goes here when set
    video_camera: str = "agentview"
    max_policy_steps: int | None = None  # overrides the suite's limit (benchmarks and tests only)
    max_restarts: int = 3  # server sessions lost within one episode before it counts as an error

    def __post_init__(self) -> None:
        if self.inflight < 1:
            raise ValueError(f"inflight is {self.inflight}, expected at least 1 episode per worker")
        if self.max_policy_steps is not None and self.max_policy_steps < 1:
            raise ValueError(f"max_policy_steps is {self.max_policy_steps}, expected >= 1 or None")

    def to_json(self) -> str:
        """JSON text: workers receive their config this way (no pickle across processes)."""
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> WorkerConfig:
        """Inverse of `to_json`."""
        raw = json.loads(text)
        policy = raw.pop("policy")
        policy["cameras"] = tuple(policy["cameras"])
        return cls(policy=PolicyConfig(**policy), **raw)


@dataclass(frozen=True)
class EvalConfig:
    """One `slotvla eval` run: suite, tasks (paper table numbers), trials, workers, output folder."""

    suite: str
    tasks: str = "all"
    trials: int = 20
    workers: int = 2
    out: str = "results/eval"
    seed: int = 0
    worker: WorkerConfig = field(default_factory=WorkerConfig)
    ray_address: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"trials is {self.trials}, expected at least 1 per task")
        if self.workers < 1:
            raise ValueError(f"workers is {self.workers}, expected at least 1")
