"""`slotvla demos`: scripted-expert demonstrations in LIBERO's HDF5 layout, parallel and resumable."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

HELP = "scripted-expert demonstrations (LIBERO HDF5 layout), one worker per task, resumable"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", action="append", required=True, help="LIBERO suite (repeatable)")
    p.add_argument("--tasks", default="all", help="'all' or table numbers like 1,3-5 (alphabetical order)")
    p.add_argument("--per-task", type=int, default=20, help="successful demos wanted per task")
    p.add_argument("--max-tries", type=int, default=50, help="initial states tried at most per task")
    p.add_argument(
        "--init-states",
        choices=("fixed", "sampled"),
        default="fixed",
        help="fixed: the suite's 50 states (the evaluation's too); sampled: fresh placements 1000.. drawn by "
        "LIBERO's samplers, disjoint from every evaluation trial",
    )
    p.add_argument(
        "--first-state",
        type=int,
        default=None,
        help="first initial state to try (default 0 fixed, 1000 sampled); noisy demos take their own, e.g. 2000, "
        "so that no scene has both a clean and a noisy demo",
    )
    p.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="std (action units) of AR(1) noise added to the executed motion, the clean action recorded "
        "(DART; docs/data.md#noise-injection); 0: none",
    )
    p.add_argument(
        "--gripper-noise",
        type=float,
        default=0.0,
        metavar="RATE",
        help="per step with the gripper commanded open, the probability that it is shut for 3-10 steps "
        "while the open label is recorded; 0: none",
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes (spawn)")
    p.add_argument("--out", required=True, help="output folder: OUT/SUITE/TASK_demo.hdf5")
    p.add_argument("--first", type=int, default=20, help="success rate is measured over the first FIRST states tried")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from slotvla.cpu_time import cpu_hours
    from slotvla.data import demo_file
    from slotvla.data.action_noise import ActionNoise
    from slotvla.data.demos import DemoJob, run_job, success_table, write_table
    from slotvla.data.pool_events import run_pool
    from slotvla.libero.env import SAMPLED_INIT_BASE, parse_task_list
    from slotvla.run_record import write_run_summary

    low = SAMPLED_INIT_BASE if args.init_states == "sampled" else 0
    if args.first_state is not None and args.first_state < low:
        print(f"slotvla demos: --first-state {args.first_state}: {args.init_states} initial states start at {low}",
              file=sys.stderr)
        return 2
    try:
        noise = ActionNoise(sigma=args.action_noise, gripper_rate=args.gripper_noise)
    except ValueError as e:
        print(f"slotvla demos: --action-noise / --gripper-noise: {e}", file=sys.stderr)
        return 2
    with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints; stdout is for --json
        jobs = [
            DemoJob(args.out, suite, t.task_id, args.per_task, args.max_tries, args.init_states, noise,
                    args.first_state)
            for suite in args.suite
            for t in parse_task_list(suite, args.tasks)
        ]
    bar = tqdm(total=len(jobs) * args.per_task, desc="demos", unit="demo", file=sys.stderr)
    counted: dict[str, int] = {}

    def on_event(kind: str, name: str, value) -> None:
        if kind == "try" and value:
            counted[name] = counted.get(name, 0) + 1
            bar.update(1)
        elif kind in ("skip", "end"):  # a finished task frees the rest of its share
            bar.update(max(0, args.per_task - counted.get(name, 0)))
            counted[name] = args.per_task
        bar.set_postfix_str(name[:40])

    ran = run_pool(run_job, jobs, args.workers, on_event)
    bar.close()
    results, cpu, wall = ran.results, ran.cpu_s, ran.wall_s
    rows = success_table(args.out, args.first)
    write_table(rows, Path(args.out) / "expert_success.json")
    new = sum(r["new_demos"] for r in results)
    files = [demo_file.demo_path(args.out, r["suite"], r["task"]) for r in results]
    recorded = [demo_file.recorded_cpu_s(f) for f in files if f.exists()]
    recorded_cpu, recorded_tries = sum(c for c, _ in recorded), sum(n for _, n in recorded)
    tries = sum(r["new_tries"] for r in results)
    summary = {
        "out": args.out,
        "workers": args.workers,
        "action_noise": noise.as_dict() if noise.active else None,
        "new_demos": new,
        "new_tries": tries,
        "wall_s": round(wall, 1),
        "demos_per_hour": round(new / wall * 3600, 1) if new else 0.0,
        "cpu_s": round(cpu, 1),
        "cpu_s_per_try": round(cpu / tries, 2) if tries else None,
        # these tasks' files over every run that wrote them (a resumed job's earlier chunks included)
        "recorded_cpu_s": round(recorded_cpu, 1),
        "recorded_tries": recorded_tries,
        "unsupported": {r["task"]: r["unsupported"] for r in results if "unsupported" in r},
        "tasks": rows,
    }
    if args.json:
        write_run_summary(args.json, summary, did_work=tries > 0)
    else:
        for r in rows:
            rate = "-" if r["rate"] is None else f"{100 * r['rate']:.0f}%"
            head = f"{r['suite']:>15} {r['task'][:70]:<70}"
            print(f"{head} {r['succeeded']:>3}/{r['tried']:<3} {rate:>5}  demos {r['demos']}")
        print(f"{new} new demos in {wall:.0f} s ({summary['demos_per_hour']} demos/hour, {args.workers} workers; "
              f"{summary['cpu_s_per_try']} CPU s per try); these files over all runs: "
              f"{recorded_tries} tries, {cpu_hours(recorded_cpu)}")
    return 0
