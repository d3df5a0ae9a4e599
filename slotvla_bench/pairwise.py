"""The one-episode phases of `slotvla bench`: gRPC calls paired with in-process steps, then in-process
steps paired with calls to the bare gRPC echo (`slotvla_bench.grpc_floor`).

A difference of two ~12 ms latencies measured minutes apart moves by more than the 2 ms it is meant to
show on a shared VM (the machine's speed drifts from minute to minute); measured pairwise, the drift and
the cache state hit both sides of each pair alike.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from slotvla_client import PolicyClient
from slotvla_client.results import ActResult

from slotvla_bench.grpc_floor import METHOD, request_bytes
from slotvla_bench.stats import p50, percentiles
from slotvla_bench.synthetic import INSTRUCTION, open_episode


class Pair(NamedTuple):
    """One gRPC call and the in-process step of the same frame that followed it."""

    call: ActResult  # its round_trip_ms, queue_ms and inference_ms (the server's model step)
    inprocess_ms: float


class FloorPair(NamedTuple):
    """One in-process step and the floor call that followed it, busy for as long as that step took."""

    inprocess_ms: float
    floor_round_trip_ms: float


def interleaved_single(
    client: PolicyClient, policy, obs, steps: int, encoding: str, floor_target=None, stream: bool = False
) -> tuple[list[Pair], list[FloorPair] | None]:
    """One episode over gRPC and one in-process, stepped in turn on the same frames -> the pairs. Then,
    with `floor_target` (a running grpc_floor server), a second phase of the same length: an in-process
    step, then a floor call whose handler is busy as long as that step took -> the floor pairs; else None.

    The floor has a phase of its own so that in the first phase each side's model step follows the
    other side's. With the echo inside each pair (gRPC, in-process, echo), the server's step followed
    the echo's busy loop and the in-process step followed the server's step, and on this project's VM
    the server's step came out slower than its pair. Nothing overlaps.
    """
    import grpc

    pairs = _interleave(client, policy, obs, steps, encoding, stream)
    if floor_target is None:
        return pairs, None
    with grpc.insecure_channel(floor_target, options=[("grpc.max_send_message_length", 64 * 2**20)]) as channel:
        return pairs, _floor_pairs(policy, obs, steps, encoding, channel.unary_unary(METHOD))


def _interleave(client, policy, obs, steps: int, encoding: str, stream: bool = False) -> list[Pair]:
    """The gRPC / in-process pairs of `interleaved_single`."""
    imgs, prop = obs[0]
    cams = list(policy.spec.cameras)
    state = policy.new_episode(INSTRUCTION, 0)
    pairs = []
    with open_episode(client, stream, 0) as ep:
        for k in range(steps):
            frame = imgs[k % len(imgs)]
            r = ep.act(frame, prop[k % len(prop)], encoding=encoding)
            images = np.stack([frame[c] for c in cams])[None]  # (1, n_cameras, H, W, 3)
            t0 = time.perf_counter()
            state = policy.step([state], images, prop[k % len(prop)][None]).states[0]
            pairs.append(Pair(r, (time.perf_counter() - t0) * 1e3))
    return pairs


def _floor_pairs(policy, obs, steps: int, encoding: str, floor_call) -> list[FloorPair]:
    """The in-process / floor pairs of `interleaved_single`; `floor_call` is the floor's method."""
    from slotvla_client.messages import act_request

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
        pairs.append(FloorPair(inprocess_ms, (time.perf_counter() - t0) * 1e3))
    return pairs


def interleaved_summary(pairs: list[Pair], floor_pairs: list[FloorPair] | None = None) -> dict:
    """The pairwise gap and what it is made of (see `interleaved_single`): the JSON's `interleaved`."""
    rtt = [p.call.round_trip_ms for p in pairs]
    inproc = [p.inprocess_ms for p in pairs]
    overhead = percentiles([p.call.round_trip_ms - p.call.queue_ms - p.call.inference_ms for p in pairs])
    out = {
        "steps": len(pairs),
        "latency_ms_p50": p50(rtt),
        "inprocess_latency_ms_p50": p50(inproc),
        "server_step_ms_p50": p50([p.call.inference_ms for p in pairs]),
        "gap_ms": percentiles([g - i for g, i in zip(rtt, inproc, strict=True)]),
        # the gap = the call's overhead + how much slower the server's step was than the paired one
        "overhead_ms": overhead,
        "server_step_minus_inprocess_ms": percentiles([p.call.inference_ms - p.inprocess_ms for p in pairs]),
    }
    if floor_pairs:
        # the floor call's round trip minus its busy time
        floor = percentiles([f.floor_round_trip_ms - f.inprocess_ms for f in floor_pairs])
        out["grpc_floor_overhead_ms"] = floor
        # two phases, so no per-call pairing: the difference of their p50s and of their means
        out["overhead_over_floor_ms"] = {k: round(overhead[k] - floor[k], 3) for k in ("p50", "mean")}
        # beside the first phase's: drift of the machine between the two phases shows here
        out["floor_phase_inprocess_latency_ms_p50"] = p50([f.inprocess_ms for f in floor_pairs])
    return out
