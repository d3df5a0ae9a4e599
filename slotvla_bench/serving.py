"""The serving benchmark behind `slotvla bench`: gRPC against in-process, same checkpoint, same batches.

1. E synthetic episodes of K steps each run concurrently against a live server through
   `slotvla_client` (one thread per episode, as E robots or E evaluator workers would), after a short
   warm-up round. Each answer carries the size of the model step it was batched into.
2. The same checkpoint is then stepped in this process, with no gRPC, at exactly the batch sizes the
   server used: that is the ceiling serving can reach, and `serving_efficiency` is the ratio.
3. One episode in-process at batch 1 gives the latency floor (`inprocess_latency_ms_p50`).
4. With one episode, a last phase alternates one gRPC call and one in-process step of the same frames,
   pair by pair (`slotvla_bench.pairwise`): `grpc_minus_inprocess_p50_ms_paired` is the median of the
   per-pair differences. A difference of two ~12 ms latencies measured minutes apart moves by more than
   the 2 ms it is meant to show on a shared VM (the machine's speed drifts from minute to minute);
   measured pairwise, the drift and the cache state hit both sides of each pair alike. The difference
   of the p50s of steps 1 and 3, `grpc_minus_inprocess_p50_ms_back_to_back`, is kept beside it.
   The floor comparison below is across two phases (a difference of p50s and of means), not paired.
   When the bench started the server itself, a second phase as long pairs each in-process step with a
   call to a bare `grpc.aio` echo (`slotvla_bench.grpc_floor`) whose handler is busy as long as that
   step took: what gRPC Python alone costs on this machine, against which the server's own overhead is
   measured.

With `repeats` > 1, steps 1 and 2 alternate and the best of each is reported (each repeat too), so
that load from other jobs on a shared machine hits both sides alike.

`server_cpus` and `client_cpus` pin the server started here (and the echo) and this process to chosen
cores (`slotvla_bench.cpu_affinity`): on a small VM a wake-up across vCPUs costs about as much as the
server's own code, so where each side runs is part of what is measured, and the JSON says where each ran.

Optionally, N idle episodes are opened (one step each) to measure the server's resident memory
growth, which needs the server's pid (known when this module started the server itself).
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from slotvla_client import PolicyClient
from slotvla_server.spawn import ServerStartError, Spawned, spawned, spawned_server

from slotvla_bench.clients import run_clients
from slotvla_bench.cpu_affinity import check_available, pinned
from slotvla_bench.pairwise import interleaved_single, interleaved_summary
from slotvla_bench.stats import p50, percentiles
from slotvla_bench.synthetic import INSTRUCTION, open_episode, synthetic_episodes


@dataclass(frozen=True)
class BenchConfig:
    """What to run; `target=None` starts a local `slotvla serve` on a free port."""

    checkpoint: str
    episodes: int = 32
    steps: int = 200
    target: str | None = None
    token: str | None = None
    tls_ca: str | None = None
    encoding: str = "raw"
    warmup_steps: int = 5
    max_batch: int | None = None  # for the server this starts; None: its default
    max_delay_ms: float | None = None
    idle_episodes: int = 0
    server_pid: int | None = None
    inprocess: bool = True
    frames: int = 8  # distinct synthetic frames per episode, cycled
    repeats: int = 1  # gRPC and in-process rounds, alternated; the best of each is reported
    torch_threads: int | None = None  # for the server started here and the in-process run alike
    grpc_floor: bool = True  # with 1 episode and a server started here: also time a bare gRPC echo
    stream: bool = False  # steps on one StreamEpisode call per episode instead of one Act each
    server_cpus: tuple[int, ...] | None = None  # cores for the server started here (and the floor); None: all
    client_cpus: tuple[int, ...] | None = None  # cores for this process: clients and the in-process run

    def __post_init__(self):
        if self.server_cpus is not None and self.target is not None:
            raise ValueError("server_cpus pins the server the bench starts; with a target, pin that server yourself")
        for cpus in (self.server_cpus, self.client_cpus):
            if cpus is not None:
                check_available(cpus)
        for name in ("episodes", "steps", "repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} is {getattr(self, name)}, expected >= 1")
        if self.idle_episodes < 0:
            raise ValueError(f"idle_episodes is {self.idle_episodes}, expected >= 0")

    def server_flags(self) -> list[str]:
        """`slotvla serve` flags for the server the bench starts (beyond checkpoint, host and ports)."""
        flags = []
        if self.max_batch is not None:
            flags += ["--max-batch", str(self.max_batch)]
        if self.max_delay_ms is not None:
            flags += ["--max-delay-ms", str(self.max_delay_ms)]
        if self.torch_threads is not None:
            flags += ["--torch-threads", str(self.torch_threads)]
        return [*flags, "--max-episodes", str(max(4096, self.episodes + self.idle_episodes + 16))]


class CallRecord(NamedTuple):
    """One gRPC call of a round, as its answer reports it."""

    round_trip_ms: float
    batch_size: int  # the model step it was batched into
    queue_ms: float  # waiting in the server's batcher
    inference_ms: float  # the server's model step

    @property
    def overhead_ms(self) -> float:
        """Round trip minus batcher wait minus model step: client, wire and server code."""
        return self.round_trip_ms - self.queue_ms - self.inference_ms


class InProcessRun(NamedTuple):
    """The same checkpoint stepped in this process (`_inprocess`)."""

    throughput: float  # steps/s over the batch sizes the server used
    latencies_ms: list[float]  # one episode at batch 1
    step_ms: list[float]  # each batch's model step


@dataclass
class Repeat:
    """One gRPC round and, when the bench runs in-process too, the in-process run after it."""

    wall_s: float
    records: list[CallRecord]
    cpu_busy_percent: float  # the machine's, during the gRPC round
    inprocess: InProcessRun | None = None
    inprocess_step_ms: list[float] | None = None  # per call, as the server's inference_ms: b times per batch of b

    @property
    def throughput(self) -> float:
        return len(self.records) / self.wall_s


def _grpc_round(
    client: PolicyClient, obs, steps: int, encoding: str, seed0: int, stream: bool = False
) -> tuple[float, list[CallRecord]]:
    """All episodes concurrently, one thread each -> (wall seconds, per-call records)."""
    records: list[list[CallRecord]] = [[] for _ in obs]

    def episode(i: int, start: threading.Barrier) -> None:
        imgs, prop = obs[i]
        with open_episode(client, stream, seed0 + i) as ep:
            start.wait()
            for k in range(steps):
                r = ep.act(imgs[k % len(imgs)], prop[k % len(prop)], encoding=encoding)
                records[i].append(CallRecord(r.round_trip_ms, r.batch_size, r.queue_ms, r.inference_ms))

    wall = run_clients(len(obs), episode)
    return wall, [r for per in records for r in per]


def _batches_used(batch_sizes: list[int]) -> list[int]:
    """Model-step sizes from per-call sizes: n calls answered at size b are n / b steps of size b."""
    counts = collections.Counter(batch_sizes)
    out = []
    for b, n in sorted(counts.items()):
        out += [b] * max(1, round(n / b))
    return out


def _inprocess(policy, obs, batches: list[int], single_steps: int) -> InProcessRun:
    """The same checkpoint in this process: steps/s over `batches`, batch-1 latencies, each batch's step."""
    spec = policy.spec
    states = [policy.new_episode(INSTRUCTION, i) for i in range(len(obs))]
    cams = list(spec.cameras)

    def batch_inputs(idx: list[int], k: int):
        images = np.stack([np.stack([obs[i][0][k % len(obs[i][0])][c] for c in cams]) for i in idx])
        proprio = np.stack([obs[i][1][k % len(obs[i][1])] for i in idx])
        return images, proprio  # (b, n_cameras, H, W, 3) uint8, (b, proprio_dim) float32

    # warm-up at each size used
    for b in sorted(set(batches)):
        idx = list(range(min(b, len(obs))))
        images, proprio = batch_inputs(idx, 0)
        policy.step([states[i] for i in idx], images, proprio)

    rr, total, busy, step_ms = 0, 0, 0.0, []
    for k, b in enumerate(batches):
        idx = [(rr + j) % len(obs) for j in range(b)]
        rr = (rr + b) % len(obs)
        # Inputs are assembled outside the timed region: the server also decodes them per call,
        # before the batch forms.
        images, proprio = batch_inputs(idx, k)
        t0 = time.perf_counter()
        result = policy.step([states[i] for i in idx], images, proprio)
        busy += time.perf_counter() - t0
        step_ms.append((time.perf_counter() - t0) * 1e3)
        for j, i in enumerate(idx):
            states[i] = result.states[j]
        total += b
    throughput = total / busy

    state = policy.new_episode(INSTRUCTION, 0)
    lat = []
    for k in range(single_steps):
        images, proprio = batch_inputs([0], k)
        t0 = time.perf_counter()
        state = policy.step([state], images, proprio).states[0]
        lat.append((time.perf_counter() - t0) * 1e3)
    return InProcessRun(throughput, lat, step_ms)


def _state_bytes(metrics_port: int | None) -> float | None:
    """The server's own count of bytes held by live episodes (slotvla_episode_state_bytes)."""
    if metrics_port is None:
        return None
    import urllib.request

    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    for line in text.splitlines():
        if line.startswith("slotvla_episode_state_bytes "):
            return float(line.split()[1])
    return None


def _idle_memory(client: PolicyClient, info, pid: int, n: int, metrics_port: int | None = None) -> dict:
    """Server RSS before and after opening `n` episodes that each take one step and then idle."""
    import psutil

    proc = psutil.Process(pid)
    obs = synthetic_episodes(info, 1, 1, seed=1)[0]
    rss0 = proc.memory_info().rss
    eps = []
    for i in range(n):
        ep = client.start_episode(INSTRUCTION, seed=i)
        ep.act(obs[0][0], obs[1][0])
        eps.append(ep)
    time.sleep(0.5)
    rss1 = proc.memory_info().rss
    held = _state_bytes(metrics_port)
    for ep in eps:
        ep.end()
    return {
        "state_bytes_per_episode": None if held is None else round(held / n),
        "idle_episodes": n,
        "rss_before_mb": round(rss0 / 2**20, 1),
        "rss_after_mb": round(rss1 / 2**20, 1),
        "rss_delta_mb": round((rss1 - rss0) / 2**20, 1),
        "rss_per_episode_kb": round((rss1 - rss0) / n / 1024, 1),
    }


def _cpus_of(pid: int | None) -> list[int] | None:
    """The cores a process may run on (its main thread's), or None when unknown."""
    import psutil

    if pid is None:
        return None
    try:
        return sorted(psutil.Process(pid).cpu_affinity())
    except (psutil.Error, AttributeError):  # gone, not ours, or a platform without affinity
        return None


def _start_floor(stack: contextlib.ExitStack, log, cpus: tuple[int, ...] | None) -> Spawned | None:
    """The bare gRPC echo, serving until `stack` closes; None (with a warning) if it would not start:
    the bench goes on."""
    floor = spawned("slotvla_bench.grpc_floor", name="the gRPC floor server", timeout_s=60.0, cpus=cpus)
    try:
        return stack.enter_context(floor)
    except ServerStartError as exc:
        log(f"warning: the gRPC floor server did not start, the bench goes on without it: {exc}")
        return None


def run_bench(cfg: BenchConfig, log=print) -> dict:
    """Run the whole benchmark -> the JSON object `slotvla bench --json` prints."""
    import psutil

    load_before = round(psutil.cpu_percent(interval=1.0), 1)
    if load_before > 20:
        log(f"warning: the CPUs were {load_before}% busy before the run; other jobs skew both measurements")
    with contextlib.ExitStack() as stack:  # closed in reverse: the floor first, then the server
        server = floor = None
        target, pid = cfg.target, cfg.server_pid
        if target is None:
            on = f" on CPUs {list(cfg.server_cpus)}" if cfg.server_cpus else ""
            log(f"starting slotvla serve on {cfg.checkpoint}{on} ...")
            server = stack.enter_context(spawned_server(cfg.checkpoint, *cfg.server_flags(), cpus=cfg.server_cpus))
            target, pid = server.target, server.pid
        # Started now, while this process has no gRPC or torch threads yet (it forks), and only beside a
        # server started here: a floor on loopback says nothing about a remote target.
        if server is not None and cfg.episodes == 1 and cfg.inprocess and cfg.grpc_floor:
            floor = _start_floor(stack, log, cfg.server_cpus)
        with pinned(cfg.client_cpus):
            return _measure(
                cfg,
                log,
                target,
                pid,
                metrics_port=server.metrics_port if server is not None else None,
                floor_target=floor.target if floor is not None else None,
                load_before=load_before,
            )


def _measure(
    cfg: BenchConfig,
    log,
    target: str,
    pid: int | None,
    *,
    metrics_port: int | None,
    floor_target: str | None,
    load_before: float,
) -> dict:
    """Everything once the servers are up: the rounds, the in-process runs, the pairs, the memory."""
    client = PolicyClient(target, token=cfg.token, tls=cfg.tls_ca, timeout_s=120.0)
    client.wait_until_ready(60.0)
    info = client.model_info()
    obs = synthetic_episodes(info, cfg.episodes, cfg.frames)
    policy = _inprocess_policy(cfg, info, log) if cfg.inprocess else None
    if cfg.warmup_steps:
        log(f"warm-up: {cfg.episodes} episodes x {cfg.warmup_steps} steps")
        _grpc_round(client, obs, cfg.warmup_steps, cfg.encoding, seed0=10_000, stream=cfg.stream)
    repeats = _repeats(cfg, log, client, obs, policy, target)
    best = max(repeats, key=lambda one: one.throughput)
    result = _grpc_summary(cfg, info, best, pid, load_before)
    if policy is not None:
        result.update(_inprocess_summary(repeats, best, result["latency_ms"]["p50"]))
        plan = policy.plan
        result["inprocess_thread_plan"] = {"lone": plan.lone, "batch": plan.batch, "measured_ms": plan.measured_ms}
    if policy is not None and cfg.episodes == 1:
        result.update(_paired_summary(cfg, log, client, policy, obs, floor_target))
    if cfg.idle_episodes:
        if pid is None:
            raise ValueError(
                "idle_episodes needs the server's pid: omit --target (bench starts it) or give --server-pid"
            )
        log(f"memory: {cfg.idle_episodes} idle episodes")
        result["idle_memory"] = _idle_memory(client, info, pid, cfg.idle_episodes, metrics_port)
    client.close()
    return result


class PlannedPolicy:
    """A policy whose every step runs with the torch thread count its `ThreadPlan` gives that batch
    size, as `slotvla serve` steps it: the in-process side is then the same model run the same way."""

    def __init__(self, policy, plan) -> None:
        self.policy, self.plan, self.spec = policy, plan, policy.spec

    def new_episode(self, *args):
        return self.policy.new_episode(*args)

    def step(self, states, images, proprio, **kwargs):
        self.plan.apply(len(states))
        return self.policy.step(states, images, proprio, **kwargs)


def _inprocess_policy(cfg: BenchConfig, info, log) -> PlannedPolicy:
    """The checkpoint loaded in this process, with `--torch-threads` or, as the server does without
    it, a thread plan timed on warm steps at batch 1 and the server's max_batch."""
    from slotvla_server.torch_threads import ThreadPlan, measure_thread_plan, usable_cores, zero_input_step

    from slotvla.policy import SlotVLAPolicy

    policy = SlotVLAPolicy.from_checkpoint(cfg.checkpoint)
    if policy.spec.checkpoint_digest != info.checkpoint_digest:
        log(f"warning: the server serves {info.checkpoint_digest}, not {policy.spec.checkpoint_digest}")
    if cfg.torch_threads:
        plan = ThreadPlan.fixed(cfg.torch_threads)
    else:
        step = zero_input_step(policy, policy.new_episode(INSTRUCTION, 0))

        for rows in sorted({1, int(info.max_batch)}):
            step(rows)  # warm, as the server is before it times
        plan = measure_thread_plan(step, usable_cores(), int(info.max_batch))
    log(f"in-process torch threads: {plan.describe()}")
    return PlannedPolicy(policy, plan)


def _repeats(cfg: BenchConfig, log, client: PolicyClient, obs, policy, target: str) -> list[Repeat]:
    """gRPC and in-process rounds in turn, so that a burst of load from other jobs hits both alike."""
    import psutil

    repeats = []
    for rep in range(cfg.repeats):
        log(f"[{rep + 1}/{cfg.repeats}] gRPC: {cfg.episodes} episodes x {cfg.steps} steps against {target}")
        cpu0 = psutil.cpu_times()
        wall, records = _grpc_round(client, obs, cfg.steps, cfg.encoding, seed0=0, stream=cfg.stream)
        cpu1 = psutil.cpu_times()
        busy = 100.0 * (1 - (cpu1.idle - cpu0.idle) / max(1e-9, sum(cpu1) - sum(cpu0)))
        one = Repeat(wall_s=wall, records=records, cpu_busy_percent=busy)
        if policy is not None:
            log(f"[{rep + 1}/{cfg.repeats}] in-process: the same checkpoint at the batch sizes the server used")
            batches = _batches_used([r.batch_size for r in records])
            one.inprocess = _inprocess(policy, obs, batches, single_steps=min(cfg.steps, 100))
            one.inprocess_step_ms = np.repeat(one.inprocess.step_ms, batches).tolist()
        repeats.append(one)
    return repeats


def _grpc_summary(cfg: BenchConfig, info, best: Repeat, pid: int | None, load_before: float) -> dict:
    """The gRPC side of the JSON, from the best round, and what was served where."""
    records = best.records
    sizes = [r.batch_size for r in records]
    return {
        "episodes": cfg.episodes,
        "steps": cfg.steps,
        "total_steps": len(records),
        "target": cfg.target if cfg.target else "local (started by bench)",
        "encoding": cfg.encoding,
        "rpc": "StreamEpisode" if cfg.stream else "Act",
        "repeats": cfg.repeats,
        "latency_ms": percentiles([r.round_trip_ms for r in records]),
        "queue_ms": percentiles([r.queue_ms for r in records]),
        "inference_ms": percentiles([r.inference_ms for r in records]),
        # per call: round trip minus batcher wait minus model step = client, wire and server code
        "overhead_ms": percentiles([r.overhead_ms for r in records]),
        "throughput_steps_per_s": round(best.throughput, 2),
        "mean_batch_size": round(float(np.mean(sizes)), 2),
        "model_steps": len(_batches_used(sizes)),
        "visual_tokens_per_step": int(info.visual_tokens_per_step),
        "gmacs_per_step": float(info.gmacs_per_step),
        "gflops_per_step": float(info.gflops_per_step),
        "variant": info.variant,
        "preset": info.preset,
        "checkpoint_digest": info.checkpoint_digest,
        "server_max_batch": int(info.max_batch),
        "server_device": info.device,
        "torch_threads": cfg.torch_threads,  # None: each side's timed thread plan (slotvla_server.torch_threads)
        "cpu_busy_percent_before": load_before,
        "cpu_busy_percent_during_grpc": round(best.cpu_busy_percent, 1),
        "cpu_count": os.cpu_count(),
        # read back from the processes, not from the flags
        "server_cpus": _cpus_of(pid),
        "client_cpus": _cpus_of(os.getpid()),
    }


def _inprocess_summary(repeats: list[Repeat], best: Repeat, grpc_p50_ms: float) -> dict:
    """The in-process side of the JSON and its ratios to the gRPC side."""
    inproc = max(one.inprocess.throughput for one in repeats)
    p50_1 = min(float(np.percentile(one.inprocess.latencies_ms, 50)) for one in repeats)
    # The model step alone, the server's (each answer's inference_ms) against the same batches
    # in-process; with one episode the interleaved pairs (`_paired_summary`) replace both.
    server_step = float(np.percentile([r.inference_ms for r in best.records], 50))
    inprocess_step = float(np.percentile(best.inprocess_step_ms, 50))
    return {
        "server_step_ms_p50": round(server_step, 3),
        "inprocess_step_ms_p50": round(inprocess_step, 3),
        "server_step_over_inprocess": round(server_step / inprocess_step, 3),
        "inprocess_throughput_steps_per_s": round(inproc, 2),
        "serving_efficiency": round(best.throughput / inproc, 3),
        # each repeat's own ratio (its two halves ran back to back, under similar load); median
        "serving_efficiency_paired_median": round(
            float(np.median([one.throughput / one.inprocess.throughput for one in repeats])), 3
        ),
        "inprocess_latency_ms_p50": round(p50_1, 3),
        # meaningful with --episodes 1: what gRPC, decoding and the batcher add to one step, as the
        # difference of two p50s measured one after the other (the paired figure is beside it then)
        "grpc_minus_inprocess_p50_ms_back_to_back": round(grpc_p50_ms - p50_1, 3),
        "each_repeat": [
            {
                "throughput_steps_per_s": round(one.throughput, 2),
                "inprocess_throughput_steps_per_s": round(one.inprocess.throughput, 2),
                "serving_efficiency": round(one.throughput / one.inprocess.throughput, 3),
                "latency_ms_p50": p50([r.round_trip_ms for r in one.records]),
                "inprocess_latency_ms_p50": p50(one.inprocess.latencies_ms),
            }
            for one in repeats
        ],
    }


def _paired_summary(cfg: BenchConfig, log, client: PolicyClient, policy, obs, floor_target: str | None) -> dict:
    """With one episode: the interleaved pairs (`slotvla_bench.pairwise`); their model steps replace the
    back-to-back ones of `_inprocess_summary`."""
    then = ", then in-process steps paired with gRPC floor calls" if floor_target else ""
    log(f"interleaved: 1 episode x {cfg.steps} steps, one gRPC call and one in-process step in turn{then}")
    pairs, floor_pairs = interleaved_single(client, policy, obs, cfg.steps, cfg.encoding, floor_target, cfg.stream)
    inter = interleaved_summary(pairs, floor_pairs)
    return {
        "interleaved": inter,
        # the median of the per-pair differences of the round trip and the in-process step
        "grpc_minus_inprocess_p50_ms_paired": inter["gap_ms"]["p50"],
        "server_step_ms_p50": inter["server_step_ms_p50"],
        "inprocess_step_ms_p50": inter["inprocess_latency_ms_p50"],
        "server_step_over_inprocess": round(inter["server_step_ms_p50"] / inter["inprocess_latency_ms_p50"], 3),
    }
