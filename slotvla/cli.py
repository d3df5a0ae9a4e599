"""The `slotvla` command: one entry point, one module per subcommand, imported only when it runs.

The registry below names each subcommand's module and its one-line help, so `slotvla --help` lists
them all without importing any, and `slotvla <command> ...` imports that command's module alone: the
core library never imports the server or the evaluator to build its parser. Every command module
defines `HELP` (the same line), `add_arguments(parser)` and `run(args) -> int`, and keeps its
top-level imports to the standard library, so that `slotvla info` starts without grpc or MuJoCo and
`slotvla eval` without torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NamedTuple


class Command(NamedTuple):
    """Where a subcommand lives and what `slotvla --help` says of it."""

    module: str
    help: str


COMMANDS: dict[str, Command] = {
    "init": Command(
        "slotvla.commands.init",
        "write a fresh (untrained) checkpoint: config.json, model.safetensors, README.md",
    ),
    "info": Command(
        "slotvla.commands.info",
        "parameters, tokens per step and measured GFLOPs per step of a checkpoint or preset",
    ),
    "demos": Command(
        "slotvla.commands.demos",
        "scripted-expert demonstrations (LIBERO HDF5 layout), one worker per task, resumable",
    ),
    "annotate": Command(
        "slotvla.commands.annotate",
        "replay LIBERO-layout demos into LIBERO+ files: RGB, depth, instance masks, boxes, relevance",
    ),
    "stats": Command(
        "slotvla.commands.stats",
        "the paper's LIBERO+ statistics table (tasks, layouts, objects, frames, boxes) for a folder",
    ),
    "preview": Command(
        "slotvla.commands.preview",
        "write a PNG of one LIBERO+ frame with its masks, boxes, instance ids and task-relevant flags",
    ),
    "serve": Command(
        "slotvla_server.commands.serve",
        "serve a checkpoint over gRPC (stateful episodes, dynamic batching, health, metrics)",
    ),
    "bench": Command(
        "slotvla_bench.commands.bench",
        "benchmark a policy server over gRPC against the same checkpoint in-process",
    ),
    "train": Command(
        "slotvla.train.command",
        "train SlotVLA: --stage 1 (slots, heads, filter) or --stage 2 (relation encoder, action decoder)",
    ),
    "eval": Command(
        "slotvla_eval.command",
        "evaluate a policy (served, scripted expert or zero action) on LIBERO, many episodes at once",
    ),
    "eval-bench": Command(
        "slotvla_bench.commands.eval_bench",
        "benchmark the evaluator: policy-only cameras vs LIBERO's two, served policy vs zero action",
    ),
    "eval-table": Command(
        "slotvla_eval.table_command",
        "print the paper's results table with one column per `slotvla eval` results folder",
    ),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser listing every subcommand; only `command`'s module is imported and its flags added."""
    parser = argparse.ArgumentParser(prog="slotvla", description="SlotVLA model, server and evaluator")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, entry in COMMANDS.items():
        p = sub.add_parser(name, help=entry.help, description=entry.help)
        if name == command:
            module = importlib.import_module(entry.module)
            module.add_arguments(p)
            p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse argv and run the chosen subcommand; its return value is the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    # the only options before the subcommand are -h/--help, so its name is the first other word
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command).parse_args(argv)
    args._argv = argv  # what this call was given (a command that starts itself again repeats it)
    return int(args._module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
