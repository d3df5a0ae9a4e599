"""`slotvla init`: write a freshly initialised checkpoint for a variant and preset."""

from __future__ import annotations

import argparse

HELP = "write a fresh (untrained) checkpoint: config.json, model.safetensors, README.md"


def add_model_flags(p: argparse.ArgumentParser) -> None:
    """Variant, preset and the paper's ablation flags, shared by init, info and train."""
    p.add_argument("--variant", choices=("orc", "oc", "dense"), default="orc")
    p.add_argument("--preset", choices=("tiny", "paper"), default="tiny")
    p.add_argument("--slots", type=int, default=None, help="slots per frame (paper: 16 L-Goal, 24 otherwise)")
    p.add_argument("--kept-slots", type=int, default=None, help="N_S kept by the filter (paper ablation: 4/8/16)")
    p.add_argument("--relation-queries", type=int, default=None, help="N_R relation tokens (orc)")
    p.add_argument("--no-filter", action="store_true", help="pass every slot downstream (filter ablation)")
    p.add_argument("--no-carryover", action="store_true", help="fresh slots every step (temporal ablation)")
    p.add_argument("--seed", type=int, default=0, help="seed of the weight initialisation")


def overrides_from(args: argparse.Namespace) -> dict:
    out: dict = {}
    if args.slots is not None:
        out["num_slots"] = args.slots
    if args.kept_slots is not None:
        out["kept_slots"] = args.kept_slots
    if args.relation_queries is not None:
        out["num_relation_queries"] = args.relation_queries
    if args.no_filter:
        out["use_filter"] = False
    if args.no_carryover:
        out["carryover"] = False
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_flags(p)
    p.add_argument("--out", required=True, help="checkpoint directory to write")


def run(args: argparse.Namespace) -> int:
    import torch

    from slotvla.checkpoint import save_checkpoint
    from slotvla.model.config import preset_config
    from slotvla.model.slotvla import SlotVLA

    if args.preset == "paper":
        raise SystemExit("slotvla init: the paper preset is a 7B-class model; use `slotvla info --preset paper`")
    torch.manual_seed(args.seed)
    model = SlotVLA(preset_config(args.variant, args.preset, **overrides_from(args)))
    out = save_checkpoint(model, args.out)
    n = sum(p.numel() for p in model.parameters())
    print(f"wrote {out} ({args.variant}, {args.preset}, {n:,} parameters)")
    return 0
