"""GPU check of the paper-scale path: DINOv2 + SigLIP + Llama-2 from local folders, LoRA, bf16, served.

    python -m slotvla_bench.paper_scale [--variant orc] [--vision DIR | --dino DIR --siglip DIR] [--llm DIR]
                                         [--work DIR] [--steps 20] [--train-batch 2] [--json FILE|-]
    python -m slotvla_bench.paper_scale --tiny --device cpu     # the same code on tiny random bases (CPU)

On a CUDA machine it builds the paper preset on the given pretrained folders, or, without them, on
random-weight folders of the paper's shapes written under --work (DINOv2-L/14, SigLIP-So400M/14 at
224 px, Llama-2-7B: about 15 GB of bf16 files), then:

1. trains one window batch of stage 1 and of stage 2 (`fit`, bf16 autocast; `--train-steps` each) on
   random frames, saving each stage's checkpoint (trained parts only, bases by digest);
2. serves the stage-2 checkpoint with `slotvla serve --device cuda` and times `Act` round trips at
   batch 1 (one episode) and batch 16 (16 episodes acting together, batched by the server);
3. times the same policy in this process at batch 1 and 16 for the step latency and peak GPU memory.

It prints one JSON object: per-step latencies (ms, medians), action tokens/s and decoder tokens/s,
peak GPU memory per phase (GiB), the card and the bases. It refuses to run without CUDA unless
--device cpu is given (meant with --tiny: the paper's shapes do not fit a CPU's patience).
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch
from slotvla_server.spawn import spawned_server
from torch.utils.data import Dataset

from slotvla.model.config import DINOV2_LARGE, LLAMA2_7B, SIGLIP_SO400M, preset_config, with_bases

# tiny shapes for --tiny: 64 px frames, patch 16 (a 4 x 4 grid), two-layer towers and LM
TINY_DINO = {"hidden_size": 32, "num_hidden_layers": 2, "num_attention_heads": 2, "mlp_ratio": 2,
             "patch_size": 16, "image_size": 64}
TINY_SIGLIP = {"hidden_size": 48, "intermediate_size": 64, "num_hidden_layers": 2, "num_attention_heads": 2,
               "patch_size": 16, "image_size": 64}
TINY_LLM = {"model_type": "llama", "hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
            "num_attention_heads": 4, "num_key_value_heads": 4, "vocab_size": 128, "max_position_embeddings": 256}
TINY_OVERRIDES = {"d_model": 64, "n_heads": 4, "slot_mlp_hidden": 64, "num_slots": 6, "kept_slots": 2,
                  "num_relation_queries": 4}
INSTRUCTION = "put the black bowl on the plate"


class RandomWindows(Dataset):
    """Windows of random frames with the LIBERO+ dataset's item contract (shapes only matter here)."""

    def __init__(self, size: int, window: int = 2, items: int = 8, objects: int = 3):
        self.size, self.window, self.items, self.objects = size, window, items, objects

    def __len__(self) -> int:
        return self.items

    def __getitem__(self, i: int) -> dict:
        g = torch.Generator().manual_seed(i)
        t, s, k = self.window, self.size, self.objects
        centres = torch.rand(t, k, 2, generator=g) * 0.5 + 0.25
        masks = torch.zeros(t, k, s, s, dtype=torch.bool)
        masks[:, :, s // 4 : s // 2, s // 4 : s // 2] = True
        return {
            "images": torch.rand(t, 3, s, s, generator=g),
            "boxes": torch.cat([centres, torch.full((t, k, 2), 0.2)], dim=-1),
            "box_valid": torch.ones(t, k, dtype=torch.bool),
            "masks": masks,
            "instance_ids": torch.arange(1, k + 1).repeat(t, 1),
            "relevant": torch.tensor([True] + [False] * (k - 1)).repeat(t, 1),
            "actions": torch.rand(t, 7, generator=g) * 2 - 1,
            "proprio": torch.randn(t, 8, generator=g),
            "instruction": INSTRUCTION,
            "episode_key": f"random/{i}",
        }


def collate(items: list[dict]) -> dict:
    return {k: (torch.stack([it[k] for it in items]) if torch.is_tensor(items[0][k]) else [it[k] for it in items])
            for k in items[0]}


def peak_gib(device: torch.device) -> float | None:
    """Peak GPU memory allocated by torch since the last reset, GiB (None off CUDA)."""
    if device.type != "cuda":
        return None
    gib = torch.cuda.max_memory_allocated(device) / 2**30
    torch.cuda.reset_peak_memory_stats(device)
    return round(gib, 3)


def free(device: torch.device) -> None:
    """Hand cached GPU blocks back after a model is dropped (nothing to do on a CPU)."""
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()


def train_stage(model, stage: int, out: Path, runtime, args) -> dict:
    """`--train-steps` steps of one stage on random windows; the stage's checkpoint goes to out."""
    from slotvla.actions import ActionCodec
    from slotvla.checkpoint import save_checkpoint
    from slotvla.train.stage1 import Stage1Objective, stage1_parameters
    from slotvla.train.stage2 import Stage2Objective, freeze_stage1, stage2_parameters
    from slotvla.train.trainer import TrainConfig, fit

    data = RandomWindows(model.cfg.image_size, window=2, items=max(8, args.train_batch))
    cfg = TrainConfig(stage=stage, steps=args.train_steps, batch_size=args.train_batch, warmup_steps=1,
                      save_every=10**6, amp=True)
    if stage == 1:
        objective, trainable, prepare = Stage1Objective(), stage1_parameters(model), None
    else:
        objective = Stage2Objective(ActionCodec(model.cfg.action_q01, model.cfg.action_q99))
        trainable, prepare = stage2_parameters(model), freeze_stage1
    result = fit(model, objective, trainable, data, collate, cfg, out / "run", runtime, data.window, prepare=prepare)
    save_checkpoint(model, out)
    return {
        "steps": result.end_step,
        "wall_s": round(result.wall_s, 3),
        "frames_per_s": round(result.frames_per_s, 2),
        "trainable_params": sum(p.numel() for p in trainable),
        "loss": round(result.final.get("loss", float("nan")), 4),
        "peak_gpu_memory_gib": peak_gib(runtime.device),
    }


def serve(checkpoint: Path, device: str, work: Path):
    """`slotvla serve --device DEVICE` on loopback, until SERVING: a context manager yielding
    `slotvla_server.spawn.Spawned`; the server's log is work/server.log."""
    flags = ("--device", device, "--max-batch", "16")
    log_path = work / "server.log"
    return spawned_server(checkpoint, *flags, metrics_port=-1, log_path=log_path, timeout_s=1800, stop_timeout_s=120)


def served_latency(target: str, batch: int, steps: int, size: int) -> list[float]:
    """Seconds per round in which `batch` episodes each send one Act at once (warm-up round untimed)."""
    from slotvla_client import PolicyClient

    rng = np.random.default_rng(0)
    frames = [{"agentview": rng.integers(0, 256, (size, size, 3), dtype=np.uint8)} for _ in range(batch)]
    with PolicyClient(target, timeout_s=600.0) as client:
        episodes = [client.start_episode(INSTRUCTION, seed=i) for i in range(batch)]
        barrier = threading.Barrier(batch + 1)

        def run(i: int) -> None:
            for _ in range(steps + 1):
                barrier.wait()
                episodes[i].act(frames[i], np.zeros(8, np.float32))
                barrier.wait()

        threads = [threading.Thread(target=run, args=(i,)) for i in range(batch)]
        for t in threads:
            t.start()
        times = []
        for r in range(steps + 1):
            barrier.wait()
            t0 = time.perf_counter()
            barrier.wait()
            if r:
                times.append(time.perf_counter() - t0)
        for t in threads:
            t.join()
        for ep in episodes:
            ep.end()
    return times


def in_process(policy, batch: int, steps: int) -> tuple[list[float], float | None]:
    """Seconds per policy step at `batch` in this process, and the peak GPU memory of those steps."""
    device = policy.device
    peak_gib(device)
    size = policy.cfg.image_size
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (batch, 1, size, size, 3), dtype=np.uint8)
    proprio = np.zeros((batch, policy.cfg.proprio_dim), np.float32)
    states = [policy.new_episode(INSTRUCTION, seed=i) for i in range(batch)]
    states = policy.step(states, images, proprio).states  # warm-up
    times = []
    for _ in range(steps):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        states = policy.step(states, images, proprio).states
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t0)
    return times, peak_gib(device)


def ms(times: list[float]) -> float:
    return round(statistics.median(times) * 1e3, 3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", choices=("orc", "oc"), default="orc")
    p.add_argument("--vision", default=None, help="fused Prismatic folder (DINOv2 + SigLIP)")
    p.add_argument("--dino", default=None, help="transformers DINOv2 folder (with --siglip)")
    p.add_argument("--siglip", default=None, help="transformers SigLIP folder (with --dino)")
    p.add_argument("--llm", default=None, help="transformers Llama folder with its tokenizer")
    p.add_argument("--work", default=None, help="folder for random bases and checkpoints (default: a temp dir)")
    p.add_argument("--device", default="cuda", help="cuda (default) or cuda:N; cpu only with --tiny")
    p.add_argument("--tiny", action="store_true", help="tiny random bases: exercises this script on a CPU")
    p.add_argument("--steps", type=int, default=20, help="timed steps per batch size")
    p.add_argument("--train-steps", type=int, default=2, help="training steps of each stage")
    p.add_argument("--train-batch", type=int, default=2, help="windows (of 2 frames) per training step")
    p.add_argument("--json", default="-", metavar="FILE", help="write the report here ('-': stdout)")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("paper_scale.py needs CUDA: torch sees no GPU on this machine (torch.cuda.is_available() is False). "
              "Run it on a GPU machine, or pass --tiny --device cpu to exercise the code on tiny models.",
              file=sys.stderr)
        return 2
    if device.type != "cuda" and not args.tiny:
        print(f"paper_scale.py: --device {args.device} is only for --tiny runs; the paper preset needs CUDA",
              file=sys.stderr)
        return 2
    work = Path(args.work or tempfile.mkdtemp(prefix="slotvla-paper-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    from slotvla.model.bases import write_random_bases
    from slotvla.model.slotvla import SlotVLA
    from slotvla.train.distributed import Runtime

    given = {k: getattr(args, k) for k in ("vision", "dino", "siglip", "llm") if getattr(args, k)}
    missing = [r for r, have in (("vision", {"vision", "dino", "siglip"} & set(given)), ("llm", "llm" in given))
               if not have]
    if missing:  # random weights of the right shapes, read through the same folder code as pretrained ones
        shapes = (TINY_DINO, TINY_SIGLIP, TINY_LLM) if args.tiny else (DINOV2_LARGE, SIGLIP_SO400M, LLAMA2_7B)
        dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
        t0 = time.perf_counter()
        made = write_random_bases(work / "bases", *shapes, fused=True, dtype=dtype, device=device)
        free(device)
        print(f"wrote random bases in {time.perf_counter() - t0:.0f} s: {made}", file=sys.stderr)
        given.update({role: made[role] for role in missing})
    if device.type == "cpu":
        torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = with_bases(preset_config(args.variant, "paper", **(TINY_OVERRIDES if args.tiny else {})), **given)
    base_dtype = torch.bfloat16 if device.type == "cuda" else None
    runtime = Runtime(rank=0, world=1, device=device)
    model = SlotVLA(cfg, base_dtype)
    report: dict = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "variant": args.variant,
        "tiny": args.tiny,
        "random_bases": missing,
        "bases": cfg.bases,
        "compute_dtype": "bfloat16" if device.type == "cuda" else "float32",
        "params": sum(p.numel() for p in model.parameters()),
    }
    peak_gib(device)
    report["train_stage1"] = train_stage(model, 1, work / "stage1", runtime, args)
    from slotvla.checkpoint import WEIGHTS_FILE, load_checkpoint

    del model  # one copy of the 7B bases on the GPU at a time
    free(device)
    model = load_checkpoint(work / "stage1", base_dtype=base_dtype)
    report["train_stage2"] = train_stage(model, 2, work / "stage2", runtime, args)
    report["checkpoint_bytes"] = (work / "stage2" / WEIGHTS_FILE).stat().st_size
    decoder_tokens = cfg.visual_tokens_per_step + len(model.tokenizer.encode(INSTRUCTION)) + 1 + cfg.action_dim - 1
    del model
    free(device)
    with serve(work / "stage2", str(device), work) as served:
        for batch in (1, 16):
            times = served_latency(served.target, batch, args.steps, cfg.image_size)
            report[f"served_b{batch}_step_ms_p50"] = ms(times)
            per_s = batch / statistics.median(times)  # episode steps per second
            report[f"served_b{batch}_action_tokens_per_s"] = round(per_s * cfg.action_dim, 1)
            report[f"served_b{batch}_decoder_tokens_per_s"] = round(per_s * decoder_tokens, 1)
    from slotvla.policy import SlotVLAPolicy

    policy = SlotVLAPolicy.from_checkpoint(work / "stage2", device)
    for batch in (1, 16):
        times, peak = in_process(policy, batch, args.steps)
        report[f"inprocess_b{batch}_step_ms_p50"] = ms(times)
        report[f"inprocess_b{batch}_peak_gpu_memory_gib"] = peak
    report["decoder_tokens_per_step"] = decoder_tokens
    text = json.dumps(report, indent=2)
    if args.json == "-":
        print(text)
    else:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
