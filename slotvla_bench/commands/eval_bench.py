"""`slotvla eval-bench`: the evaluator's two speed checks (`slotvla_bench.eval_throughput`), as one JSON object."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys

HELP = "benchmark the evaluator: policy-only cameras vs LIBERO's two, served policy vs zero action"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `slotvla eval-bench` flags."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="start `slotvla serve` on this checkpoint for the benchmark")
    src.add_argument("--target", help="HOST:PORT of a server already running on this machine")
    parser.add_argument("--what", choices=("all", "cameras", "served"), default="all")
    parser.add_argument("--suite", default="libero_object")
    parser.add_argument("--tasks", default="1", help="tasks (paper numbers) for the served benchmark")
    parser.add_argument("--camera-steps", type=int, default=100, help="env steps per camera measurement")
    parser.add_argument("--trials", type=int, default=None,
                        help="episodes per task in each served run (default: 6 per episode in flight on a worker)")
    parser.add_argument("--max-steps", type=int, default=60, help="policy steps per benchmark episode")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--inflight", type=int, default=None,
                        help="episodes each worker keeps in flight (default: `slotvla eval`'s)")
    parser.add_argument("--repeats", type=int, default=2,
                        help="alternate the compared runs this many times and keep the best of each")
    parser.add_argument("--json", nargs="?", const="-", default="-", metavar="FILE",
                        help="write the JSON object into FILE instead of stdout")


def _server(checkpoint: str):
    """`slotvla serve` in a child process on a free port until SERVING (a context manager yielding
    `slotvla_server.spawn.Spawned`)."""
    from slotvla_server.spawn import spawned_server

    # On loopback: the benchmark's clients are on this machine, and nothing else should reach it.
    # On its defaults, as a user starts it: its timed thread plan (slotvla_server.torch_threads) keeps
    # a team of threads only where one is clearly faster, so it does not fight the simulator workers.
    return spawned_server(checkpoint, metrics_port=-1, stop_timeout_s=40)


def _report(result: dict) -> str:
    lines = []
    if "cameras" in result:
        c = result["cameras"]
        lines.append(f"cameras: {'+'.join(c['policy_cameras'])} {c['image_size']}px "
                     f"{c['policy_env_steps_per_s']} steps/s vs LIBERO default "
                     f"{'+'.join(c['default_cameras'])} 128px {c['default_env_steps_per_s']} steps/s: "
                     f"{c['ratio']}x (goal >= {c['goal']}x); per CPU second {c['policy_env_steps_per_cpu_s']} "
                     f"vs {c['default_env_steps_per_cpu_s']}: {c['ratio_cpu']}x")
    if "served" in result:
        s = result["served"]
        lat = s["served"]["policy_latency_ms"]
        lines.append(f"served: {s['workers']} workers x {s['inflight']} in flight, served "
                     f"{s['served']['env_steps_per_s']} steps/s vs zero action "
                     f"{s['zero']['env_steps_per_s']} steps/s: {s['ratio']}x (goal >= {s['goal']}x); "
                     f"served latency p50 {lat['p50']} ms p99 {lat['p99']} ms, "
                     f"mean batch {s['served'].get('mean_batch_size')}"
                     + (f", server CPU {s['served']['server_cpu_ms_per_policy_step']} ms per policy step"
                        if "server_cpu_ms_per_policy_step" in s["served"] else ""))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmarks; JSON on stdout (or FILE), a readable report on stderr."""
    os.environ.setdefault("LP_NUM_THREADS", "1")
    result: dict = {"machine": {"cpus": os.cpu_count()}}
    try:
        _measure(args, result)
    except (RuntimeError, ValueError) as e:
        print(f"slotvla eval-bench: {e}", file=sys.stderr)
        return 1
    print(_report(result), file=sys.stderr)
    text = json.dumps(result)
    if args.json == "-":
        print(text)
    else:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    ok = all(result[k]["ratio"] >= result[k]["goal"] for k in ("cameras", "served") if k in result)
    return 0 if ok else 1


def _measure(args: argparse.Namespace, result: dict) -> None:
    from slotvla_client import PolicyClient

    from slotvla_bench.eval_throughput import camera_bench, throughput_bench

    with contextlib.redirect_stdout(sys.stderr), (
        _server(args.checkpoint) if args.checkpoint else contextlib.nullcontext(None)
    ) as server:
        target = server.target if server is not None else args.target
        client = PolicyClient(target, timeout_s=10.0)
        info = client.model_info()
        client.close()
        result["model"] = {"variant": str(info.variant), "cameras": list(info.cameras),
                           "image_size": int(info.image_size)}
        if args.what in ("all", "cameras"):
            print("measuring env steps/s: policy cameras vs LIBERO's two ...", file=sys.stderr)
            result["cameras"] = camera_bench(args.suite, int(args.tasks.split(",")[0].split("-")[0]),
                                             tuple(info.cameras), int(info.image_size), args.camera_steps,
                                             args.repeats)
        if args.what in ("all", "served"):
            from slotvla_eval.config import default_inflight

            inflight = default_inflight(args.workers, args.inflight)
            trials = 6 * inflight if args.trials is None else args.trials
            print(f"measuring env steps/s: served vs zero action, {args.workers} workers ...", file=sys.stderr)
            result["served"] = throughput_bench(target, args.suite, args.tasks, trials, args.max_steps,
                                                args.workers, inflight, args.repeats,
                                                server_pid=server.pid if server is not None else None)
