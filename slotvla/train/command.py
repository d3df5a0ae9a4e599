"""`slotvla train`: stage 1 (object-centric encoder) or stage 2 (relations + action decoder).

    slotvla train --stage 1 --data DIR --out CKPT1 [--variant orc|oc] [ablation flags]
    slotvla train --stage 2 --data DIR --init CKPT1 --out CKPT2 [--as-variant oc]
    torchrun --nproc-per-node G -m slotvla.cli train ...            (DDP, one process per GPU)

A killed run restarted with the same command resumes from OUT/train_state_stage{N}.
"""

from __future__ import annotations

import argparse

HELP = "train SlotVLA: --stage 1 (slots, heads, filter) or --stage 2 (relation encoder, action decoder)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from slotvla.commands.init import add_model_flags

    p.add_argument("--stage", type=int, choices=(1, 2), required=True)
    p.add_argument(
        "--data",
        required=True,
        help="LIBERO+ dataset directory (slotvla annotate --out), or several joined by commas (clean and noisy demos)",
    )
    p.add_argument("--out", required=True, help="checkpoint directory to write (and resume in)")
    p.add_argument("--init", default=None, help="checkpoint to start from (stage 2: the stage-1 checkpoint)")
    add_model_flags(p)  # used when there is no --init; ablation flags also override an --init config
    p.add_argument(
        "--as-variant",
        choices=("orc", "oc"),
        default=None,
        help="stage 2: train this variant on --init's stage-1 encoder (orc and oc share stage 1)",
    )
    p.add_argument("--suites", default=None, help="comma-separated suites to train on (default: all in --data)")
    p.add_argument("--split", choices=("train", "all"), default="train", help="episodes to train on")
    p.add_argument("--window", type=int, default=4, help="consecutive frames per window (slots carried)")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=8, help="windows per step and per process")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--warmup-steps", type=int, default=50)
    p.add_argument("--weight-decay", type=float, default=0.01)
    p.add_argument("--grad-clip", type=float, default=1.0)
    p.add_argument("--save-every", type=int, default=100)
    p.add_argument("--stop-after", type=int, default=None, help="stop after this many steps (resume later)")
    p.add_argument("--workers", type=int, default=0, help="data loader worker processes")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--no-amp", action="store_true", help="train in float32 on GPU too")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1 on CPU)")
    p.add_argument(
        "--procs",
        default="auto",
        help="on a CPU, local processes that share each step's --batch-size (DDP); auto: for stage 2 one "
        "per usable core, as many as divide the batch evenly, and one for stage 1; 1: one process",
    )
    p.add_argument("--track-temperature", type=float, default=0.1, help="tau of the tracking loss")
    p.add_argument("--track-gap", type=int, default=1, help="frames apart that still count as nearby")
    p.add_argument(
        "--relevance-rank",
        type=float,
        default=0.0,
        help="stage 1: weight of the filter's ranking loss beside its BCE (relevant slots above the rest)",
    )
    p.add_argument(
        "--match-objectness",
        type=float,
        default=0.0,
        help="stage 1: weight of -sigmoid(objectness) in the Hungarian matching cost (DETR's class cost)",
    )
    p.add_argument(
        "--match-relevance",
        type=float,
        default=0.0,
        help="stage 1: weight of -sigmoid(relevance) in the matching cost of task-relevant objects",
    )
    p.add_argument(
        "--no-proprio-norm",
        action="store_true",
        help="stage 2: feed the decoder raw proprio instead of standardising it with the data's mean / std",
    )
    p.add_argument(
        "--fed-token-noise",
        type=float,
        default=0.0,
        help="stage 2: probability that a teacher-forced action token is replaced by a random bin",
    )
    p.add_argument("--quality-windows", type=int, default=256, help="val windows for stage-1 quality")
    p.add_argument("--json", default=None, metavar="FILE", help="write the summary JSON to FILE ('-': stdout)")


def run(args: argparse.Namespace) -> int:
    import os
    import shlex
    import sys

    from slotvla.commands.init import bases_from, overrides_from
    from slotvla.train.run import TrainRequest, run_training

    overrides = overrides_from(args)
    if args.as_variant is not None:
        if args.stage != 2 or args.init is None:
            raise SystemExit("--as-variant needs --stage 2 and --init (a stage-1 checkpoint to build on)")
        overrides["variant"] = args.as_variant
    _split_over_cores(args)

    request = TrainRequest(
        stage=args.stage,
        data=args.data,
        out=args.out,
        init=args.init,
        variant=args.variant,
        preset=args.preset,
        overrides=overrides,
        bases=bases_from(args),
        suites=tuple(args.suites.split(",")) if args.suites else None,
        split=args.split,
        window=args.window,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        weight_decay=args.weight_decay,
        grad_clip=args.grad_clip,
        save_every=args.save_every,
        stop_after=args.stop_after,
        workers=args.workers,
        device=args.device,
        amp=not args.no_amp,
        threads=args.threads,
        seed=args.seed,
        track_temperature=args.track_temperature,
        track_gap=args.track_gap,
        relevance_rank=args.relevance_rank,
        match_objectness=args.match_objectness,
        match_relevance=args.match_relevance,
        quality_windows=args.quality_windows,
        fed_token_noise=args.fed_token_noise,
        normalize_proprio=not args.no_proprio_norm,
        command="slotvla " + shlex.join(getattr(args, "_argv", sys.argv[1:])),
    )
    summary = run_training(request)
    if os.environ.get("RANK", "0") == "0":  # every rank returns a summary; rank 0's is the run's
        from slotvla.run_record import write_run_summary

        write_run_summary(args.json, summary, did_work=True)
        sys.stderr.flush()
    return 0


def _split_over_cores(args: argparse.Namespace) -> None:
    """Stage 2 (and dense) on a CPU, outside a launcher's process group: start one rank per usable
    core in this process's place, each with its share of the step's batch
    (`slotvla.train.local_processes`). Returns when this process trains alone."""
    import os
    import sys

    from slotvla.cores import usable_cores
    from slotvla.train.local_processes import processes_for, relaunch

    if "WORLD_SIZE" in os.environ:
        return
    if args.procs == "auto" and args.stage == 1:
        # stage 1's tracking loss contrasts each slot with the other episodes' slots in its batch: a
        # share of the batch per process would see fewer of them, so auto keeps it in one process
        return
    import torch

    kind = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else torch.device(args.device).type
    if kind != "cpu":  # GPUs: one process each, started by the user's torchrun
        if args.procs != "auto":
            raise SystemExit(f"slotvla train: --procs {args.procs} splits a step over CPU processes; on {kind}, "
                             "start one process per GPU with torchrun instead")  # fmt: skip
        return
    try:
        n = processes_for(args.procs, args.batch_size, usable_cores(), args.threads or 1)
    except ValueError as exc:
        raise SystemExit(f"slotvla train: {exc}") from None
    if n == 1:
        return
    print(f"slotvla train: {n} processes on {usable_cores()} cores, a batch of {args.batch_size // n} each "
          f"(--procs 1 for one process)", file=sys.stderr)  # fmt: skip
    relaunch(n, getattr(args, "_argv", sys.argv[1:]))
