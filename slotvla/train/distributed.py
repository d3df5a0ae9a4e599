"""Process-group setup for one CPU, one GPU, or several GPUs under `torchrun` (DDP)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Runtime:
    """Where this process trains: its rank among `world` processes and its device."""

    rank: int
    world: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Rank 0 writes logs, plots, training states and checkpoints."""
        return self.rank == 0


def setup_runtime(device: str = "auto") -> Runtime:
    """Join the torchrun process group when WORLD_SIZE > 1; pick cuda:LOCAL_RANK, cuda or cpu."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    dev = torch.device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", local if world > 1 else (dev.index or 0))
        torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    return Runtime(rank=rank, world=world, device=dev)


def mean_across(values: dict[str, float], runtime: Runtime) -> dict[str, float]:
    """Average logged scalars over ranks (identity in a single process)."""
    if runtime.world == 1 or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=runtime.device)
    dist.all_reduce(t)
    return {k: float(v) / runtime.world for k, v in zip(keys, t.tolist(), strict=True)}


def barrier(runtime: Runtime) -> None:
    """Wait for every rank (no-op in a single process)."""
    if runtime.world > 1:
        dist.barrier()


def sum_over_ranks(value: float, runtime: Runtime) -> float:
    """`value` summed over every rank (each rank must call it at the same point); itself in one process.
    CPU seconds, for one: a run's cost is all its processes' time, not rank 0's."""
    if runtime.world == 1:
        return value
    total = torch.tensor([value], dtype=torch.float64, device=runtime.device)  # NCCL reduces GPU tensors only
    dist.all_reduce(total)
    return float(total.item())


def teardown(runtime: Runtime) -> None:
    """Leave the process group if this process joined one."""
    if runtime.world > 1 and dist.is_initialized():
        dist.destroy_process_group()
