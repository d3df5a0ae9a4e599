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
    bases = p.add_argument_group("pretrained bases (local folders, see docs/paper_scale.md)")
    bases.add_argument("--vision", default=None, help="fused Prismatic folder holding DINOv2 and SigLIP")
    bases.add_argument("--dino", default=None, help="transformers DINOv2 folder (with --siglip)")
    bases.add_argument("--siglip", default=None, help="transformers SigLIP (vision) folder (with --dino)")
    bases.add_argument("--llm", default=None, help="transformers causal LM folder with its tokenizer (Llama-2)")


def bases_from(args: argparse.Namespace) -> dict[str, str]:
    """{role: folder} of the base flags given."""
    return {role: getattr(args, role) for role in ("vision", "dino", "siglip", "llm") if getattr(args, role)}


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
    from slotvla.model.config import preset_config, with_bases
    from slotvla.model.slotvla import SlotVLA

    bases = bases_from(args)
    if args.preset == "paper" and "llm" not in bases:
        raise SystemExit(
            "slotvla init: the paper preset with random weights is a 7B-class model; give its pretrained "
            "folders (--llm and --vision or --dino/--siglip), or use `slotvla info --preset paper`"
        )
    torch.manual_seed(args.seed)
    model = SlotVLA(with_bases(preset_config(args.variant, args.preset, **overrides_from(args)), **bases))
    out = save_checkpoint(model, args.out)
    n = sum(p.numel() for p in model.parameters())
    print(f"wrote {out} ({args.variant}, {args.preset}, {n:,} parameters)")
    return 0
