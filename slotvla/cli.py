"""The `slotvla` command: one entry point, one module per subcommand, each imported lazily.

Every command module defines `HELP` (one line), `add_arguments(parser)` and `run(args) -> int`, and
keeps its top-level imports to the standard library, so that `slotvla info` starts without grpc or
MuJoCo and `slotvla eval` without torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> module that implements it (see the module docstring for the protocol)
COMMANDS: dict[str, str] = {
    "init": "slotvla.commands.init",
    "info": "slotvla.commands.info",
    "demos": "slotvla.commands.demos",
    "annotate": "slotvla.commands.annotate",
    "stats": "slotvla.commands.stats",
    "preview": "slotvla.commands.preview",
    "serve": "slotvla_server.commands.serve",
    "bench": "slotvla_bench.commands.bench",
    "train": "slotvla.train.command",
    "eval": "slotvla_eval.command",
    "eval-bench": "slotvla_bench.commands.eval_bench",
    "eval-table": "slotvla_eval.table_command",
}


def build_parser() -> argparse.ArgumentParser:
    """The full parser, with every subcommand's flags."""
    parser = argparse.ArgumentParser(prog="slotvla", description="SlotVLA model, server and evaluator")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse argv and run the chosen subcommand; its return value is the exit code."""
    args = build_parser().parse_args(argv)
    return int(args._module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
