"""The serving benchmark behind `slotvla bench`: gRPC against in-process, same checkpoint, same batches.

1. E synthetic episodes of K steps each run concurrently against a live server through
   `slotvla_client` (one thread per episode, as E robots or E evaluator workers would), after a short
   warm-up round. Each answer carries the size of the model step it was batched into.
2. The same checkpoint is then stepped in this process, with no gRPC, at exactly the batch sizes the
   server used: that is the ceiling serving can reach, and `serving_efficiency` is the ratio.
3. One episode in-process at batch 1 gives the latency floor (`inprocess_latency_ms_p50`).
4. With one episode, a last phase alternates one gRPC call and one in-process step of the same frames,
   pair by pair: `grpc_minus_inprocess_p50_ms` is the median of the per-pair differences. A difference
   of two ~12 ms latencies measured minutes apart moves by more than the 2 ms it is meant to show on
   a shared VM (the machine's speed drifts from minute to minute); measured pairwise, the drift and
   the cache state hit both sides of each pair alike. The back-to-back figure is kept beside it.
   The floor comparison below is across two phases (a difference of p50s and of means), not paired.
   When the bench started the server itself, a second phase as long pairs each in-process step with a
   call to a bare `grpc.aio` echo (`grpc_floor`) whose handler is busy as long as that step took: what
   gRPC Python alone costs on this machine, against which the server's own overhead is measured.

With `repeats` > 1, steps 1 and 2 alternate and the best of each is reported (each repeat too), so
that load from other jobs on a shared machine hits both sides alike.

`server_cpus` and `client_cpus` pin the server started here (and the echo) and this process to chosen
cores (`slotvla_server.cpu_affinity`): on a small VM a wake-up across vCPUs costs about as much as the
server's own code, so where each side runs is part of what is measured, and the JSON says where each ran.

Optionally, N idle episodes are opened (one step each) to measure the server's resident memory
growth, which needs the server's pid (known when this module started the server itself).
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from slotvla_client import PolicyClient

from slotvla_server.cpu_affinity import check_available, pin_calling_thread, pinned

INSTRUCTION = "put the black bowl on the plate"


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


def percentiles(values_ms, qs=(50, 90, 99)) -> dict[str, float]:
    """{"p50": ..., "p90": ..., "p99": ..., "mean": ...} of a list of milliseconds."""
    arr = np.asarray(values_ms, dtype=np.float64)
    out = {f"p{q}": round(float(np.percentile(arr, q)), 3) for q in qs}
    out["mean"] = round(float(arr.mean()), 3)
    return out


def _die_with_parent() -> None:
    """In the child (Linux): get SIGTERM when the bench process dies, so a killed run leaves no server."""
    import contextlib
    import ctypes
    import signal

    # without libc's prctl, stop() still ends the server on a normal exit
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # 1 = PR_SET_PDEATHSIG


class ChildServer:
    """A server module run as `python -m MODULE ARGS --ready-file F` in a child process; stopped with
    SIGTERM. The module writes F (JSON with at least `port` and `pid`) once it is serving."""

    def __init__(self, module: str, args: list[str], cpus: tuple[int, ...] | None = None) -> None:
        """`cpus`: the cores the child runs on (None: those of this process)."""
        self._dir = tempfile.TemporaryDirectory(prefix="slotvla-bench-")
        self.ready_file = Path(self._dir.name) / "ready.json"
        self.log_path = Path(self._dir.name) / "server.log"
        cmd = [sys.executable, "-m", module, *args, "--ready-file", str(self.ready_file)]
        self._log = open(self.log_path, "w")  # noqa: SIM115  (closed in stop())

        def preexec() -> None:  # in the child, between fork and exec
            _die_with_parent()
            if cpus is not None:
                pin_calling_thread(cpus)

        linux = sys.platform.startswith("linux")
        self.proc = subprocess.Popen(
            cmd, stdout=self._log, stderr=subprocess.STDOUT, preexec_fn=preexec if linux else None
        )
        self.info: dict = {}
        self.port = self.pid = None

    def wait_ready(self, timeout_s: float = 180.0):
        """Block until the server wrote its ready file (it is serving then)."""
        deadline = time.monotonic() + timeout_s
        while not self.ready_file.exists():
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"{self.proc.args[2]} exited with {self.proc.returncode}:\n{self.log_path.read_text()[-3000:]}"
                )
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.proc.args[2]} not ready after {timeout_s} s; log: {self.log_path}")
            time.sleep(0.1)
        self.info = json.loads(self.ready_file.read_text())
        self.port, self.pid = self.info["port"], self.info["pid"]
        return self

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        """SIGTERM and wait (kill after 60 s)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        self._dir.cleanup()


class LocalServer(ChildServer):
    """`slotvla serve` on free local ports; SIGTERM makes it drain gracefully."""

    def __init__(self, checkpoint: str, extra_args: list[str], cpus: tuple[int, ...] | None = None) -> None:
        args = ["serve", "--checkpoint", checkpoint, "--host", "127.0.0.1", "--port", "0", "--metrics-port", "0"]
        super().__init__("slotvla.cli", [*args, *extra_args], cpus)
        self.metrics_port = None

    def wait_ready(self, timeout_s: float = 180.0) -> LocalServer:
        super().wait_ready(timeout_s)
        self.metrics_port = self.info["metrics_port"]
        return self


def _synthetic(info, episodes: int, frames: int, seed: int = 0):
    """Per episode: a few random upright frames per camera and proprio vectors, cycled over steps."""
    rng = np.random.default_rng(seed)
    size = info.image_size
    obs = []
    for _ in range(episodes):
        imgs = [
            {cam: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for cam in info.cameras} for _ in range(frames)
        ]
        prop = rng.normal(0, 0.1, (frames, info.proprio_dim)).astype(np.float32)
        obs.append((imgs, prop))
    return obs


def _open(client: PolicyClient, stream: bool, seed: int):
    """An episode of the bench's instruction: steps by StreamEpisode (`stream`) or by unary Act."""
    return (client.stream_episode if stream else client.start_episode)(INSTRUCTION, seed=seed)


def _grpc_round(client: PolicyClient, obs, steps: int, encoding: str, seed0: int, stream: bool = False):
    """All episodes concurrently, one thread each -> (wall seconds, per-call records)."""
    barrier = threading.Barrier(len(obs) + 1)
    records: list[list[tuple[float, int, float, float]]] = [[] for _ in obs]
    errors: list[BaseException] = []

    def episode(i: int) -> None:
        imgs, prop = obs[i]
        try:
            with _open(client, stream, seed0 + i) as ep:
                barrier.wait()
                for k in range(steps):
                    r = ep.act(imgs[k % len(imgs)], prop[k % len(prop)], encoding=encoding)
                    records[i].append((r.round_trip_ms, r.batch_size, r.queue_ms, r.inference_ms))
        except BaseException as exc:
            errors.append(exc)
            barrier.abort()

    threads = [threading.Thread(target=episode, args=(i,), daemon=True) for i in range(len(obs))]
    for t in threads:
        t.start()
    barrier.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    if errors:
        raise errors[0]
    return wall, [r for per in records for r in per]


def _batches_used(batch_sizes: list[int]) -> list[int]:
    """Model-step sizes from per-call sizes: n calls answered at size b are n / b steps of size b."""
    counts = collections.Counter(batch_sizes)
    out = []
    for b, n in sorted(counts.items()):
        out += [b] * max(1, round(n / b))
    return out


def _inprocess(policy, obs, batches: list[int], single_steps: int):
    """(throughput over `batches` in steps/s, batch-1 latencies in ms, each batch's step ms) for the
    same checkpoint."""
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
    return throughput, lat, step_ms


def _interleaved_single(
    client: PolicyClient, policy, obs, steps: int, encoding: str, floor_target=None, stream: bool = False
):
    """One episode over gRPC and one in-process, stepped in turn on the same frames -> per step
    (ActResult of the gRPC call, in-process step ms). Then, with `floor_target` (a running grpc_floor
    server), a second phase of the same length: an in-process step, then a floor call whose handler is
    busy as long as that step took -> per step (in-process ms, floor round trip ms); else None.

    The floor has a phase of its own so that in the first phase each side's model step follows the
    other side's. With the echo inside each pair (gRPC, in-process, echo), the server's step followed
    the echo's busy loop and the in-process step followed the server's step, and on this project's VM
    the server's step came out slower than its pair. Nothing overlaps.
    """
    import grpc

    from .grpc_floor import METHOD

    pairs = _interleave(client, policy, obs, steps, encoding, stream)
    if floor_target is None:
        return pairs, None
    with grpc.insecure_channel(floor_target, options=[("grpc.max_send_message_length", 64 * 2**20)]) as channel:
        return pairs, _floor_pairs(policy, obs, steps, encoding, channel.unary_unary(METHOD))


def _interleave(client, policy, obs, steps: int, encoding: str, stream: bool = False):
    """The gRPC / in-process pairs of `_interleaved_single`."""
    imgs, prop = obs[0]
    cams = list(policy.spec.cameras)
    state = policy.new_episode(INSTRUCTION, 0)
    pairs = []
    with _open(client, stream, 0) as ep:
        for k in range(steps):
            frame = imgs[k % len(imgs)]
            r = ep.act(frame, prop[k % len(prop)], encoding=encoding)
            images = np.stack([frame[c] for c in cams])[None]  # (1, n_cameras, H, W, 3)
            t0 = time.perf_counter()
            state = policy.step([state], images, prop[k % len(prop)][None]).states[0]
            pairs.append((r, (time.perf_counter() - t0) * 1e3))
    return pairs


def _floor_pairs(policy, obs, steps: int, encoding: str, floor_call):
    """The in-process / floor pairs of `_interleaved_single`; `floor_call` is the floor's method."""
    from slotvla_client.messages import act_request

    from .grpc_floor import request_bytes

    imgs, prop = obs[0]
    cams = list(policy.spec.cameras)
    # the same bytes the policy server gets
    payloads = [
        act_request("0" * 32, k, imgs[k], prop[k], encoding=encoding).SerializeToString() for k in range(len(imgs))
    ]
    floor_call(request_bytes(0.0, payloads[0]), timeout=60)  # connect before timing
    state = policy.new_episode(INSTRUCTION, 0)
    pairs = []
    for k in range(steps):
        frame = imgs[k % len(imgs)]
        images = np.stack([frame[c] for c in cams])[None]
        t0 = time.perf_counter()
        state = policy.step([state], images, prop[k % len(prop)][None]).states[0]
        inprocess_ms = (time.perf_counter() - t0) * 1e3
        data = request_bytes(inprocess_ms, payloads[k % len(imgs)])
        t0 = time.perf_counter()
        floor_call(data, timeout=60)
        pairs.append((inprocess_ms, (time.perf_counter() - t0) * 1e3))
    return pairs


def _interleaved_summary(pairs, floor_pairs=None) -> dict:
    """The pairwise gap and what it is made of (see `_interleaved_single`)."""
    rtt = [r.round_trip_ms for r, _ in pairs]
    inproc = [i for _, i in pairs]
    overhead = percentiles([r.round_trip_ms - r.queue_ms - r.inference_ms for r, _ in pairs])
    out = {
        "steps": len(pairs),
        "latency_ms_p50": round(float(np.percentile(rtt, 50)), 3),
        "inprocess_latency_ms_p50": round(float(np.percentile(inproc, 50)), 3),
        "server_step_ms_p50": round(float(np.percentile([r.inference_ms for r, _ in pairs], 50)), 3),
        "gap_ms": percentiles([g - i for g, i in zip(rtt, inproc, strict=True)]),
        # the gap = the call's overhead + how much slower the server's step was than the paired one
        "overhead_ms": overhead,
        "server_step_minus_inprocess_ms": percentiles([r.inference_ms - i for r, i in pairs]),
    }
    if floor_pairs:
        floor = percentiles([f - i for i, f in floor_pairs])  # the floor call's round trip minus its busy time
        out["grpc_floor_overhead_ms"] = floor
        # two phases, so no per-call pairing: the difference of their p50s and of their means
        out["overhead_over_floor_ms"] = {k: round(overhead[k] - floor[k], 3) for k in ("p50", "mean")}
        # beside the first phase's: drift of the machine between the two phases shows here
        out["floor_phase_inprocess_latency_ms_p50"] = round(float(np.percentile([i for i, _ in floor_pairs], 50)), 3)
    return out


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
    obs = _synthetic(info, 1, 1, seed=1)[0]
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


def _start_floor(log, cpus: tuple[int, ...] | None) -> ChildServer | None:
    """The bare gRPC echo, serving; None (with a warning) if it would not start: the bench goes on."""
    floor = ChildServer("slotvla_server.grpc_floor", [], cpus)
    try:
        return floor.wait_ready(60.0)
    except (RuntimeError, TimeoutError) as exc:
        floor.stop()
        log(f"warning: the gRPC floor server did not start, the bench goes on without it: {exc}")
        return None


def run_bench(cfg: BenchConfig, log=print) -> dict:
    """Run the whole benchmark -> the JSON object `slotvla bench --json` prints."""
    import psutil

    load_before = round(psutil.cpu_percent(interval=1.0), 1)
    if load_before > 20:
        log(f"warning: the CPUs were {load_before}% busy before the run; other jobs skew both measurements")
    server = floor = None
    target, pid = cfg.target, cfg.server_pid
    try:
        if target is None:
            extra = []
            if cfg.max_batch is not None:
                extra += ["--max-batch", str(cfg.max_batch)]
            if cfg.max_delay_ms is not None:
                extra += ["--max-delay-ms", str(cfg.max_delay_ms)]
            if cfg.torch_threads is not None:
                extra += ["--torch-threads", str(cfg.torch_threads)]
            extra += ["--max-episodes", str(max(4096, cfg.episodes + cfg.idle_episodes + 16))]
            on = f" on CPUs {list(cfg.server_cpus)}" if cfg.server_cpus else ""
            log(f"starting slotvla serve on {cfg.checkpoint}{on} ...")
            server = LocalServer(cfg.checkpoint, extra, cfg.server_cpus)
            server.wait_ready()
            target, pid = server.target, server.pid
        # Started now, while this process has no gRPC or torch threads yet (it forks), and only beside a
        # server started here: a floor on loopback says nothing about a remote target.
        if server is not None and cfg.episodes == 1 and cfg.inprocess and cfg.grpc_floor:
            floor = _start_floor(log, cfg.server_cpus)
        with pinned(cfg.client_cpus):
            return _measure(cfg, log, target, pid, server=server, floor=floor, load_before=load_before)
    finally:
        if floor is not None:
            floor.stop()
        if server is not None:
            server.stop()


def _measure(
    cfg: BenchConfig,
    log,
    target: str,
    pid: int | None,
    *,
    server: LocalServer | None,
    floor: ChildServer | None,
    load_before: float,
) -> dict:
    """Everything once the servers are up: the rounds, the in-process runs, the pairs, the memory."""
    import psutil

    client = PolicyClient(target, token=cfg.token, tls=cfg.tls_ca, timeout_s=120.0)
    client.wait_until_ready(60.0)
    info = client.model_info()
    obs = _synthetic(info, cfg.episodes, cfg.frames)
    policy = None
    if cfg.inprocess:
        import torch

        from slotvla.policy import SlotVLAPolicy

        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        policy = SlotVLAPolicy.from_checkpoint(cfg.checkpoint)
        if policy.spec.checkpoint_digest != info.checkpoint_digest:
            log(f"warning: the server serves {info.checkpoint_digest}, not {policy.spec.checkpoint_digest}")
    if cfg.warmup_steps:
        log(f"warm-up: {cfg.episodes} episodes x {cfg.warmup_steps} steps")
        _grpc_round(client, obs, cfg.warmup_steps, cfg.encoding, seed0=10_000, stream=cfg.stream)
    # gRPC and in-process alternate, so that a burst of load from other jobs hits both alike;
    # the best of each is kept.
    repeats = []
    for rep in range(cfg.repeats):
        log(f"[{rep + 1}/{cfg.repeats}] gRPC: {cfg.episodes} episodes x {cfg.steps} steps against {target}")
        cpu0 = psutil.cpu_times()
        wall, records = _grpc_round(client, obs, cfg.steps, cfg.encoding, seed0=0, stream=cfg.stream)
        cpu1 = psutil.cpu_times()
        busy = 100.0 * (1 - (cpu1.idle - cpu0.idle) / max(1e-9, sum(cpu1) - sum(cpu0)))
        one = {"wall": wall, "records": records, "throughput": len(records) / wall, "cpu_busy": busy}
        if policy is not None:
            log(f"[{rep + 1}/{cfg.repeats}] in-process: the same checkpoint at the batch sizes the server used")
            sizes = [r[1] for r in records]
            batches = _batches_used(sizes)
            one["inprocess"], one["lat1"], steps_ms = _inprocess(policy, obs, batches, single_steps=min(cfg.steps, 100))
            # per call, as the server's inference_ms is: a batch of b counts b times
            one["inprocess_step_ms"] = np.repeat(steps_ms, batches).tolist()
        repeats.append(one)
    best = max(repeats, key=lambda one: one["throughput"])
    records = best["records"]
    rtt = [r[0] for r in records]
    sizes = [r[1] for r in records]
    result: dict = {
        "episodes": cfg.episodes,
        "steps": cfg.steps,
        "total_steps": len(records),
        "target": target if cfg.target else "local (started by bench)",
        "encoding": cfg.encoding,
        "rpc": "StreamEpisode" if cfg.stream else "Act",
        "repeats": cfg.repeats,
        "latency_ms": percentiles(rtt),
        "queue_ms": percentiles([r[2] for r in records]),
        "inference_ms": percentiles([r[3] for r in records]),
        # per call: round trip minus batcher wait minus model step = client, wire and server code
        "overhead_ms": percentiles([r[0] - r[2] - r[3] for r in records]),
        "throughput_steps_per_s": round(best["throughput"], 2),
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
        "torch_threads": cfg.torch_threads,
        "cpu_busy_percent_before": load_before,
        "cpu_busy_percent_during_grpc": round(best["cpu_busy"], 1),
        "cpu_count": os.cpu_count(),
        # read back from the processes, not from the flags
        "server_cpus": _cpus_of(pid),
        "client_cpus": _cpus_of(os.getpid()),
    }
    if policy is not None:
        inproc = max(one["inprocess"] for one in repeats)
        p50_1 = min(float(np.percentile(one["lat1"], 50)) for one in repeats)
        back_to_back_gap = result["latency_ms"]["p50"] - p50_1
        # The model step alone, the server's (each answer's inference_ms) against the same batches
        # in-process; with one episode the interleaved pairs below replace both.
        server_step = float(np.percentile([r[3] for r in records], 50))
        inprocess_step = float(np.percentile(best["inprocess_step_ms"], 50))
        result.update(
            server_step_ms_p50=round(server_step, 3),
            inprocess_step_ms_p50=round(inprocess_step, 3),
            server_step_over_inprocess=round(server_step / inprocess_step, 3),
            inprocess_throughput_steps_per_s=round(inproc, 2),
            serving_efficiency=round(best["throughput"] / inproc, 3),
            # each repeat's own ratio (its two halves ran back to back, under similar load); median
            serving_efficiency_paired_median=round(
                float(np.median([one["throughput"] / one["inprocess"] for one in repeats])), 3
            ),
            inprocess_latency_ms_p50=round(p50_1, 3),
            # meaningful with --episodes 1: what gRPC, decoding and the batcher add to one step
            grpc_minus_inprocess_p50_ms=round(back_to_back_gap, 3),
            grpc_minus_inprocess_p50_ms_back_to_back=round(back_to_back_gap, 3),
            each_repeat=[
                {
                    "throughput_steps_per_s": round(one["throughput"], 2),
                    "inprocess_throughput_steps_per_s": round(one["inprocess"], 2),
                    "serving_efficiency": round(one["throughput"] / one["inprocess"], 3),
                    "latency_ms_p50": round(float(np.percentile([r[0] for r in one["records"]], 50)), 3),
                    "inprocess_latency_ms_p50": round(float(np.percentile(one["lat1"], 50)), 3),
                }
                for one in repeats
            ],
        )
    if policy is not None and cfg.episodes == 1:
        then = ", then in-process steps paired with gRPC floor calls" if floor else ""
        log(f"interleaved: 1 episode x {cfg.steps} steps, one gRPC call and one in-process step in turn{then}")
        pairs, floor_pairs = _interleaved_single(
            client, policy, obs, cfg.steps, cfg.encoding, floor.target if floor else None, cfg.stream
        )
        inter = result["interleaved"] = _interleaved_summary(pairs, floor_pairs)
        result["grpc_minus_inprocess_p50_ms"] = inter["gap_ms"]["p50"]
        result["server_step_ms_p50"] = inter["server_step_ms_p50"]
        result["inprocess_step_ms_p50"] = inter["inprocess_latency_ms_p50"]
        result["server_step_over_inprocess"] = round(inter["server_step_ms_p50"] / inter["inprocess_latency_ms_p50"], 3)
    if cfg.idle_episodes:
        if pid is None:
            raise ValueError(
                "idle_episodes needs the server's pid: omit --target (bench starts it) or give --server-pid"
            )
        log(f"memory: {cfg.idle_episodes} idle episodes")
        metrics_port = server.metrics_port if server is not None else None
        result["idle_memory"] = _idle_memory(client, info, pid, cfg.idle_episodes, metrics_port)
    client.close()
    return result
