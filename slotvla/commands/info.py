"""`slotvla info`: parameters, visual tokens and measured GMACs/GFLOPs per step."""

from __future__ import annotations

import argparse
import json
import sys

from slotvla.commands.init import add_model_flags, bases_from, overrides_from

HELP = "parameters, tokens per step and measured GFLOPs per step of a checkpoint or preset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", help="checkpoint directory (else --variant/--preset)")
    add_model_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from slotvla.accounting import model_report, preset_report

    if args.checkpoint:
        from slotvla.checkpoint import load_checkpoint

        report = model_report(load_checkpoint(args.checkpoint))
        report["checkpoint"] = args.checkpoint
    elif bases_from(args):  # a preset on pretrained folders: built for real (the folders are read)
        from slotvla.model.config import preset_config, with_bases
        from slotvla.model.slotvla import SlotVLA

        cfg = with_bases(preset_config(args.variant, args.preset, **overrides_from(args)), **bases_from(args))
        report = model_report(SlotVLA(cfg))
    else:
        report = preset_report(args.variant, args.preset, **overrides_from(args))
    if args.json:
        json.dump(report, sys.stdout)
        sys.stdout.write("\n")
    else:
        for k, v in report.items():
            print(f"{k:>24}: {v}")
    return 0
