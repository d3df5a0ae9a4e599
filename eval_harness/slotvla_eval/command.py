"""`slotvla eval`: run the LIBERO protocol over a suite with many episodes in flight (see README, eval)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

HELP = "evaluate a policy (served, scripted expert or zero action) on LIBERO, many episodes at once"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `slotvla eval` flags."""
    who = parser.add_argument_group("policy")
    who.add_argument("--target", default="", help="HOST:PORT of a `slotvla serve` server")
    who.add_argument("--policy", choices=("served", "scripted", "zero"), default=None,
                     help="served (needs --target; the default), scripted (the privileged-state expert) or "
                          "zero (the dummy action: the simulator-only limit)")
    who.add_argument("--token", default=None, help="bearer token for the server")
    who.add_argument("--label", default="",
                     help="how the summary names the served policy (default: its variant and HOST:PORT)")
    who.add_argument("--deadline-s", type=float, default=10.0, help="deadline of each Act call (s)")
    who.add_argument("--server-wait-s", type=float, default=30.0,
                     help="how long an unavailable server is retried before the episode errs (s)")
    who.add_argument("--cameras", default="agentview",
                     help="comma-separated cameras the zero policy renders (served: from ModelInfo)")
    who.add_argument("--image-size", type=int, default=128, help="camera size for the zero policy (px)")
    what = parser.add_argument_group("episodes")
    what.add_argument("--suite", required=True,
                      help="libero_spatial | libero_object | libero_goal | libero_10 | libero_90")
    what.add_argument("--tasks", default="all", help="'all' or paper table numbers, e.g. 1,2 or 1-5")
    what.add_argument("--trials", type=int, default=20, help="trials per task (initial states 0..N-1)")
    what.add_argument("--seed", type=int, default=0, help="base seed; each episode's seed derives from it")
    what.add_argument("--max-steps", type=int, default=None,
                      help="override the suite's policy step limit (benchmarks only; not the protocol)")
    how = parser.add_argument_group("workers and output")
    how.add_argument("--workers", type=int, default=2, help="worker processes (or Ray actors)")
    how.add_argument("--inflight", type=int, default=None,
                     help="episodes each worker keeps in flight, each with its own env (default 4, fewer "
                          "where this machine's free memory would not hold about 1 GB per env)")
    how.add_argument("--ray", default=None, metavar="ADDRESS",
                     help="run workers as Ray actors on the cluster at ADDRESS ('local': a private instance)")
    how.add_argument("--out", default=None, help="results folder (default results/eval/<suite>); "
                                                 "running again resumes it")
    how.add_argument("--video", action="store_true", help="one MP4 per episode in OUT/videos")
    how.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    how.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    how.add_argument("--json", nargs="?", const="-", default=None, metavar="FILE",
                     help="print the summary as one JSON object on stdout (or into FILE)")


def build_config(args: argparse.Namespace):
    """EvalConfig from parsed flags (the one place argv turns into config)."""
    from slotvla_eval.config import EvalConfig, PolicyConfig, WorkerConfig, default_inflight

    kind = args.policy or "served"
    cameras = tuple(c.strip() for c in args.cameras.split(",") if c.strip()) if kind == "zero" else ()
    policy = PolicyConfig(kind=kind, target=args.target, token=args.token, deadline_s=args.deadline_s,
                          server_wait_s=args.server_wait_s, cameras=cameras, image_size=args.image_size,
                          label=args.label)
    inflight = default_inflight(args.workers, args.inflight)
    worker = WorkerConfig(policy=policy, inflight=inflight, video_dir="videos" if args.video else None,
                          max_policy_steps=args.max_steps)
    return EvalConfig(suite=args.suite, tasks=args.tasks, trials=args.trials, workers=args.workers,
                      out=args.out or f"results/eval/{args.suite}", seed=args.seed, worker=worker,
                      ray_address=args.ray, progress=not args.no_progress)


def run(args: argparse.Namespace) -> int:
    """Run or resume the evaluation; print where the results are (and the summary with --json)."""
    try:
        cfg = build_config(args)
    except ValueError as e:
        print(f"slotvla eval: {e}", file=sys.stderr)
        return 2
    from slotvla_eval.runner import run_eval
    from slotvla_eval.scheduler import RunAborted
    from slotvla_eval.termination import Terminated, sigterm_raises

    try:
        # LIBERO prints to stdout; keep stdout for the one JSON object.
        with sigterm_raises(), contextlib.redirect_stdout(sys.stderr):
            summary = run_eval(cfg, write_plots_files=not args.no_plots)
    except (ValueError, RunAborted) as e:
        print(f"slotvla eval: {e}", file=sys.stderr)
        return 1
    except Terminated as e:
        print(f"slotvla eval: stopped by SIGTERM; the finished episodes and this run's cost are in {cfg.out}: "
              "the same command resumes it", file=sys.stderr)  # fmt: skip
        return e.code
    o = summary["overall"]
    print(f"{cfg.suite}: success {o['success_rate']} over {o['episodes']} episodes, {o['errors']} errors, "
          f"{o['env_steps_per_s']} env steps/s; results in {cfg.out}", file=sys.stderr)
    if args.json == "-":
        print(json.dumps(summary))
    elif args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=2)
    return 0 if o["errors"] == 0 else 3
