"""`slotvla annotate`: LIBERO+ annotations (boxes, masks, ids, depth, relevance) from LIBERO-layout demos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "replay LIBERO-layout demos into LIBERO+ files: RGB, depth, instance masks, boxes, relevance"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--demos", required=True, help="folder of */*_demo.hdf5 files, or one such file")
    p.add_argument("--out", required=True, help="output folder: OUT/SUITE/TASK.hdf5")
    p.add_argument("--suite", action="append", help="only these suites (repeatable; default all found)")
    p.add_argument("--per-task", type=int, default=10, help="demos annotated per task (the first ones)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (spawn), one task file each")
    p.add_argument("--camera", default="agentview")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from slotvla.cpu_time import cpu_hours
    from slotvla.data.annotate import AnnotateJob, plus_path, recorded_cpu_s, run_job
    from slotvla.data.pool_events import run_pool
    from slotvla.run_record import write_run_summary

    root = Path(args.demos)
    files = [root] if root.is_file() else sorted(root.glob("*/*_demo.hdf5"))
    if args.suite:
        files = [f for f in files if f.parent.name in args.suite]
    if not files:
        print(f"--demos {args.demos}: no */*_demo.hdf5 files found", file=sys.stderr)
        return 2
    jobs = [AnnotateJob(str(f), args.out, args.per_task, args.camera, args.image_size) for f in files]
    bar = tqdm(total=len(jobs) * args.per_task, desc="annotate", unit="demo", file=sys.stderr)
    frames = 0

    def on_event(kind: str, name: str, value) -> None:
        nonlocal frames
        if kind == "demo":
            frames += value
            bar.update(1)
        bar.set_postfix_str(f"{frames} frames, {name[:30]}")

    ran = run_pool(run_job, jobs, args.workers, on_event)
    bar.close()
    results, cpu, wall = ran.results, ran.cpu_s, ran.wall_s
    new_frames = sum(r["frames"] for r in results)
    files = [plus_path(args.out, r["suite"], r["task"]) for r in results]
    recorded = [recorded_cpu_s(f) for f in files if f.exists()]
    recorded_cpu, recorded_frames = sum(c for c, _ in recorded), sum(n for _, n in recorded)
    summary = {
        "out": args.out,
        "workers": args.workers,
        "demos": sum(r["demos"] for r in results),
        "frames": new_frames,
        "wall_s": round(wall, 1),
        "frames_per_s": round(new_frames / wall, 2) if new_frames else 0.0,
        "cpu_s": round(cpu, 1),
        "cpu_s_per_frame": round(cpu / new_frames, 4) if new_frames else None,
        # these tasks' files over every run that wrote them (a resumed job's earlier chunks included)
        "recorded_cpu_s": round(recorded_cpu, 1),
        "recorded_frames": recorded_frames,
        "tasks": results,
    }
    if args.json:
        write_run_summary(args.json, summary, did_work=new_frames > 0)
    else:
        print(f"{summary['demos']} demos, {new_frames} frames in {wall:.0f} s "
              f"({summary['frames_per_s']} frames/s, {args.workers} workers; "
              f"{summary['cpu_s_per_frame']} CPU s per frame); these files over all runs: "
              f"{recorded_frames} frames, {cpu_hours(recorded_cpu)}")
    return 0
