"""`slotvla train --stage 2` on a CPU splits each step's batch over local processes, one per usable core.

Why processes and not threads: measured on the 2-vCPU VM, quiet, on the main-table L-Object data (batch 8
x window 4), one process ran stage 2 (ORC) at 81.7 frames/s and two processes with a batch of 4 each at
139.7 (1.71x); stage 1 (24 slots) went from 80-82 to 119-122 frames/s with `--procs 2`, while one
process with 2 intra-op threads (OMP_WAIT_POLICY=PASSIVE) ran it at 74 against 75 with one thread: the
small model's ops are too short for a team of threads to pay, while two processes each run a whole step.

The same data either way: the sampler draws one global batch of `--batch-size` windows per step and
each process takes its share (`StepBatchSampler`), and gradients are averaged over them (DDP over gloo),
so 2 x 4 reads the same windows in the same order as 1 x 8. Stage 2's loss is a mean over windows of
each window's own terms, so it is the same objective, and the random draws inside it (slot noise, fed
token noise) are the whole step's, of which each rank keeps its rows (`window.batch_draw`). Stage 1 is
not split unless asked (`--procs N`): its tracking loss contrasts each slot with the slots of the other
episodes in the batch, so a share of the batch would see fewer of them, and its losses are normalised
over each share (a toy run's first-step loss: 11.5 against 12.2).

The processes are started by torch's own launcher (`torch.distributed.run`, as `torchrun` would), which
replaces this process: a SIGTERM to it (`timeout`) reaches every rank through the launcher, which
starts them in sessions of their own; a SIGKILL to the launcher leaves them running.
"""

from __future__ import annotations

import os
import sys

SPLIT_BATCH_ENV = "SLOTVLA_TRAIN_SPLIT_BATCH"  # set for the ranks: --batch-size is the step's total


def processes_for(requested: str, batch_size: int, cores: int, threads: int = 1) -> int:
    """How many local processes share a step: `requested` "auto" gives the most that fit the cores
    (each with `threads` intra-op threads) and divide the batch evenly; a number must divide it."""
    if requested == "auto":
        fit = max(1, cores // max(1, threads))
        return max(n for n in range(1, min(fit, batch_size) + 1) if batch_size % n == 0)
    try:
        n = int(requested)
    except ValueError:
        raise ValueError(f"--procs is {requested!r}, expected 'auto' or a whole number of processes") from None
    if n < 1 or batch_size % n:
        raise ValueError(f"--procs is {n}, expected a number >= 1 that divides --batch-size {batch_size}")
    return n


def split_batch(batch_size: int, world: int) -> int:
    """This rank's share of the step's batch when the local launcher started it, else `batch_size`."""
    if os.environ.get(SPLIT_BATCH_ENV) != "1":
        return batch_size  # one process, or a torchrun the user started: --batch-size is per process
    if batch_size % world:
        raise ValueError(f"--batch-size {batch_size} does not split evenly over {world} processes")
    return batch_size // world


def relaunch(processes: int, argv: list[str]) -> None:
    """Replace this process with torch's launcher running `slotvla <argv>` in `processes` ranks."""
    os.environ[SPLIT_BATCH_ENV] = "1"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={processes}",
           "-m", "slotvla.cli", *argv]  # fmt: skip
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, cmd)
