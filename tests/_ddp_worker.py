"""Run under torchrun by test_train_ddp.py: a few stage-1 steps with DDP on CPU (gloo)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _windows import ToyWindows, collate
from test_train import _model

from slotvla.train.distributed import setup_runtime, sum_over_ranks, teardown
from slotvla.train.stage1 import Stage1Objective, stage1_parameters
from slotvla.train.trainer import TrainConfig, fit
from slotvla.train.window import batch_draw


def main(out: str) -> None:
    torch.set_num_threads(1)
    runtime = setup_runtime("cpu")
    model = _model()
    cfg = TrainConfig(stage=1, steps=3, batch_size=2, warmup_steps=1, save_every=50)
    result = fit(model, Stage1Objective(), stage1_parameters(model), ToyWindows(size=64), collate, cfg, out, runtime, 3)
    flat = torch.cat([p.detach().flatten() for p in stage1_parameters(model)])
    torch.manual_seed(11)  # every rank's generator in the same state, as a run's seed leaves them
    noise = batch_draw(torch.randn, (2, 3))  # this rank's 2 rows of the step's 4
    Path(out, f"rank{runtime.rank}.json").write_text(
        json.dumps(
            {
                "world": runtime.world,
                "end": result.end_step,
                "sum": float(flat.double().sum()),
                "head": flat[:64].tolist(),
                "ranks_sum": sum_over_ranks(runtime.rank + 1.0, runtime),
                "noise": noise.tolist(),
            }
        )
    )
    teardown(runtime)


if __name__ == "__main__":
    main(sys.argv[1])
