"""SlotVLA Serve against a plain websocket + msgpack policy server, same checkpoint, same client load.

    python -m slotvla_bench.websocket_compare --checkpoint checkpoints/slotvla-orc-tiny \
        [--clients 1,4,16] [--steps 100] [--rounds 3] [--json FILE]

Starts both servers on loopback (`slotvla serve` on its defaults, `slotvla_bench/websocket_server.py` with
its one torch thread), then for each load C runs C client threads in this process, one episode of
`--steps` steps each, against the websocket server, `slotvla serve` over unary Act and over
StreamEpisode, in turn, so the machine's drift hits all three alike; three such rounds by default, the
best of each kept, since this project's VM has stretches of minutes at half speed that one 3-second
run of one server can fall into alone. Prints calls/s (all calls over the wall time) and the p50
round trip side by side, and one JSON object with `--json`. Each server also reports its model step
per call (ours its `inference_ms`, the websocket server its `step_ms`), so the round trip splits into
the step and the rest: transport, wake-ups and each server's code around the step.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import threading
import time

import msgpack
import numpy as np
from slotvla_client import PolicyClient
from slotvla_server.spawn import spawned, spawned_server
from websockets.sync.client import connect

from slotvla_bench.clients import run_clients

INSTRUCTION = "put the black bowl on the plate"
WARMUP_STEPS = 5


def _frames(info, clients: int, frames: int = 8):
    """Per client: `frames` random upright images per camera and proprio vectors, cycled over steps."""
    rng = np.random.default_rng(0)
    size = info.image_size
    return [
        [
            (
                {cam: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for cam in info.cameras},
                rng.normal(0, 0.1, info.proprio_dim).astype(np.float32),
            )
            for _ in range(frames)
        ]
        for _ in range(clients)
    ]


def _ws_episode(url: str, cameras, obs, steps: int, seed: int, start: threading.Barrier, calls: list) -> None:
    with connect(url, compression=None, max_size=2**24) as ws:
        ws.send(msgpack.packb({"instruction": INSTRUCTION, "seed": seed}))
        for k in range(WARMUP_STEPS + steps):
            if k == WARMUP_STEPS:
                start.wait()
            images, proprio = obs[k % len(obs)]
            image = np.stack([images[c] for c in cameras]).tobytes()  # (n_cameras, H, W, 3)
            t0 = time.perf_counter()
            ws.send(msgpack.packb({"image": image, "proprio": proprio.tobytes()}))
            answer = msgpack.unpackb(ws.recv())
            np.frombuffer(answer["action"], np.float32)
            if k >= WARMUP_STEPS:
                calls.append(((time.perf_counter() - t0) * 1e3, answer["step_ms"]))  # (round trip, step) ms


def _grpc_episode(client: PolicyClient, stream: bool, obs, steps: int, seed: int, start, calls: list) -> None:
    opened = client.stream_episode if stream else client.start_episode
    with opened(INSTRUCTION, seed=seed) as ep:
        for k in range(WARMUP_STEPS + steps):
            if k == WARMUP_STEPS:
                start.wait()
            images, proprio = obs[k % len(obs)]
            t0 = time.perf_counter()
            result = ep.act(images, proprio)
            if k >= WARMUP_STEPS:
                calls.append(((time.perf_counter() - t0) * 1e3, result.inference_ms))


def _load(episode, clients: int, *args) -> dict:
    """`clients` threads each run `episode(obs_i, *args, seed, barrier, calls)`, where each call appends
    (round trip ms, the server's model step ms) -> calls/s, p50 round trip, p50 step, and the p50 of
    round trip minus step per call: what the transport and the server's code around the step cost."""
    *head, obs, steps = args
    calls: list[list[tuple[float, float]]] = [[] for _ in range(clients)]
    wall = run_clients(clients, lambda i, start: episode(*head, obs[i], steps, i, start, calls[i]))
    every = [c for per in calls for c in per]
    return {
        "calls_per_s": round(len(every) / wall, 1),
        "latency_ms_p50": round(statistics.median(rtt for rtt, _ in every), 2),
        "server_step_ms_p50": round(statistics.median(step for _, step in every), 2),
        "around_step_ms_p50": round(statistics.median(rtt - step for rtt, step in every), 2),
    }


def compare(checkpoint: str, clients: list[int], steps: int, rounds: int, log=print) -> dict:
    """Both servers up, each load in turn on each -> {"clients": {C: {websocket, unary, streamed}}}."""
    import psutil

    with contextlib.ExitStack() as stack:  # both stopped on the way out, ours first
        ws_args = ("--checkpoint", checkpoint, "--port", "0")
        ws = stack.enter_context(spawned("slotvla_bench.websocket_server", *ws_args, name="the websocket server"))
        ours = stack.enter_context(spawned_server(checkpoint))
        client = PolicyClient(ours.target, timeout_s=120.0)
        info = client.model_info()
        url = f"ws://127.0.0.1:{ws.port}"
        obs = _frames(info, max(clients))
        out: dict = {"cpu_busy_percent_before": psutil.cpu_percent(interval=1.0), "steps": steps, "clients": {}}
        for c in clients:
            best: dict[str, dict] = {}
            for _ in range(rounds):
                runs = {
                    "websocket": _load(_ws_episode, c, url, list(info.cameras), obs, steps),
                    "slotvla_unary": _load(_grpc_episode, c, client, False, obs, steps),
                    "slotvla_streamed": _load(_grpc_episode, c, client, True, obs, steps),
                }
                for name, run in runs.items():
                    if name not in best or run["calls_per_s"] > best[name]["calls_per_s"]:
                        best[name] = run
            ws_rate = best["websocket"]["calls_per_s"]
            best["unary_over_websocket"] = round(best["slotvla_unary"]["calls_per_s"] / ws_rate, 2)
            best["streamed_over_websocket"] = round(best["slotvla_streamed"]["calls_per_s"] / ws_rate, 2)
            out["clients"][str(c)] = best
            log(_row(c, best))
        client.close()
        return out


def _row(c: int, r: dict) -> str:
    def cell(name: str) -> str:
        x = r[name]
        split = f"{x['latency_ms_p50']:5.1f} / {x['server_step_ms_p50']:5.1f} / {x['around_step_ms_p50']:4.2f}"
        return f"{x['calls_per_s']:6.1f} ({split})"

    return (
        f"{c:>7} | {cell('websocket')} | {cell('slotvla_unary')} | {cell('slotvla_streamed')} | "
        f"{r['unary_over_websocket']:.2f}x / {r['streamed_over_websocket']:.2f}x"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--clients", default="1,4,16", help="comma-separated client counts (default 1,4,16)")
    p.add_argument("--steps", type=int, default=100, help="timed steps per client (default 100)")
    p.add_argument("--rounds", type=int, default=3, help="rounds per load; the best of each server is kept")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the JSON object here ('-': stdout)")
    args = p.parse_args()
    try:
        clients = [int(x) for x in args.clients.split(",")]
    except ValueError:
        p.error(f"--clients is {args.clients!r}, expected comma-separated counts such as 1,4,16")
    if any(c < 1 for c in clients) or args.steps < 1 or args.rounds < 1:
        p.error("--clients, --steps and --rounds must be >= 1")
    err = sys.stderr
    # each cell: calls/s (p50 ms of the round trip / the server's step / the round trip minus the step)
    head = ("websocket calls/s (rtt / step / rest)", "slotvla unary", "slotvla streamed")
    print(f"{'clients':>7} | " + " | ".join(f"{h:<33}" for h in head) + " | ours/ws", file=err)
    result = compare(args.checkpoint, clients, args.steps, args.rounds, log=lambda m: print(m, file=err, flush=True))
    text = json.dumps(result, indent=2)
    if args.json == "-":
        print(text)
    elif args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
