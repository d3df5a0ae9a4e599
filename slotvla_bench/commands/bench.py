"""`slotvla bench`: gRPC serving throughput and latency against the same checkpoint in-process.

    slotvla bench --checkpoint CKPT --episodes 32 --steps 200 --json results/bench.json

Without `--target`, it starts `slotvla serve` on free local ports and stops it afterwards. Progress
goes to stderr; `--json` writes one JSON object (stdout, or FILE). See slotvla_bench.serving.
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "benchmark a policy server over gRPC against the same checkpoint in-process"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="checkpoint directory (served, and run in-process)")
    p.add_argument("--target", default=None, help="HOST:PORT of a running server (default: start one here)")
    p.add_argument("--episodes", type=int, default=32, help="concurrent synthetic episodes (default 32)")
    p.add_argument("--steps", type=int, default=200, help="steps per episode (default 200)")
    p.add_argument("--warmup-steps", type=int, default=5, help="steps per episode in a warm-up round first")
    p.add_argument("--encoding", choices=("raw", "png", "jpeg"), default="raw", help="image encoding on the wire")
    p.add_argument("--token", default=None, help="bearer token of the server")
    p.add_argument(
        "--stream", action="store_true", help="each episode's steps on one StreamEpisode call (default: unary Act)"
    )
    p.add_argument("--tls-ca", default=None, help="PEM CA certificate: connect with TLS")
    p.add_argument("--max-batch", type=int, default=None, help="for the server started here")
    p.add_argument("--max-delay-ms", type=float, default=None, help="for the server started here")
    p.add_argument("--idle-episodes", type=int, default=0, help="also measure server RSS growth for N idle episodes")
    p.add_argument("--server-pid", type=int, default=None, help="pid of --target's server (for --idle-episodes)")
    p.add_argument("--repeats", type=int, default=1, help="alternate gRPC and in-process rounds; keep the best")
    p.add_argument("--torch-threads", type=int, default=None, help="torch threads, server and in-process alike")
    p.add_argument("--no-inprocess", action="store_true", help="skip the in-process comparison")
    p.add_argument(
        "--no-grpc-floor", action="store_true", help="with --episodes 1: skip timing a bare gRPC echo beside the server"
    )
    p.add_argument(
        "--server-cpus",
        type=_cpus,
        default=None,
        metavar="LIST",
        help="cores for the server started here, e.g. 0 or 0-3 (Linux; default: all)",
    )
    p.add_argument(
        "--client-cpus",
        type=_cpus,
        default=None,
        metavar="LIST",
        help="cores for the bench's clients and in-process run, e.g. 1 (Linux; default: all)",
    )
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="FILE", help="write one JSON object")


def _cpus(text: str) -> tuple[int, ...]:
    from slotvla_bench.cpu_affinity import parse_cpus

    try:
        return parse_cpus(text)
    except ValueError as exc:  # argparse shows this message and exits 2
        raise argparse.ArgumentTypeError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from slotvla_server.torch_threads import prefer_passive_openmp

    prefer_passive_openmp()  # the in-process run waits as the server it is compared with does
    from slotvla_bench.serving import BenchConfig, run_bench

    try:
        cfg = BenchConfig(
            checkpoint=args.checkpoint,
            episodes=args.episodes,
            steps=args.steps,
            target=args.target,
            token=args.token,
            tls_ca=args.tls_ca,
            encoding=args.encoding,
            warmup_steps=args.warmup_steps,
            max_batch=args.max_batch,
            max_delay_ms=args.max_delay_ms,
            idle_episodes=args.idle_episodes,
            server_pid=args.server_pid,
            inprocess=not args.no_inprocess,
            repeats=args.repeats,
            torch_threads=args.torch_threads,
            grpc_floor=not args.no_grpc_floor,
            stream=args.stream,
            server_cpus=args.server_cpus,
            client_cpus=args.client_cpus,
        )
    except ValueError as exc:
        print(f"slotvla bench: error: {exc}", file=sys.stderr)
        return 2
    result = run_bench(cfg, log=lambda msg: print(msg, file=sys.stderr, flush=True))
    text = json.dumps(result, indent=None if args.json == "-" else 2)
    if args.json == "-":
        print(text)
    elif args.json:
        from pathlib import Path

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    if not args.json or args.json != "-":
        keys = (
            "episodes",
            "steps",
            "latency_ms",
            "throughput_steps_per_s",
            "inprocess_throughput_steps_per_s",
            "serving_efficiency",
            "serving_efficiency_paired_median",
            "inprocess_latency_ms_p50",
            "server_step_ms_p50",
            "inprocess_step_ms_p50",
            "server_step_over_inprocess",
            "grpc_minus_inprocess_p50_ms_paired",
            "grpc_minus_inprocess_p50_ms_back_to_back",
            "interleaved",
            "mean_batch_size",
            "visual_tokens_per_step",
            "gflops_per_step",
            "idle_memory",
            "server_cpus",
            "client_cpus",
        )
        for k in keys:
            if k in result:
                print(f"{k:>32}: {result[k]}", file=sys.stderr)
    return 0
