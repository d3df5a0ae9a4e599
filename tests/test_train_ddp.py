"""DDP through torchrun: two CPU processes (gloo) train in lockstep and write one state."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

HERE = Path(__file__).resolve().parent


@pytest.mark.slow
def test_two_process_ddp_keeps_ranks_identical(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(HERE.parent)}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        str(HERE / "_ddp_worker.py"),
        str(tmp_path),
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0 = json.loads((tmp_path / "rank0.json").read_text())
    r1 = json.loads((tmp_path / "rank1.json").read_text())
    assert r0["world"] == r1["world"] == 2 and r0["end"] == r1["end"] == 3
    assert r0["head"] == r1["head"] and r0["sum"] == r1["sum"]  # gradients were all-reduced
    assert r0["ranks_sum"] == r1["ranks_sum"] == 1.0 + 2.0  # a run's CPU seconds: every rank's
    torch.manual_seed(11)
    assert torch.tensor(r0["noise"] + r1["noise"]).equal(torch.randn(4, 3))  # the step's draw, split by rank
    log = (tmp_path / "loss_stage1.jsonl").read_text().splitlines()
    assert [json.loads(x)["step"] for x in log] == [1, 2, 3]  # rank 0 alone logs
    assert (tmp_path / "train_state_stage1" / "state.json").is_file()
