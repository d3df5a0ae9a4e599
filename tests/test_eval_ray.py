"""`--ray`: the same workers as Ray actors on a local Ray instance give the same episode records."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from slotvla_eval.backends import ThreadWorker
from slotvla_eval.config import EvalConfig, PolicyConfig, WorkerConfig
from slotvla_eval.results import read_jsonl
from slotvla_eval.runner import run_eval

pytestmark = pytest.mark.sim

KEYS = ("task", "trial", "seed", "success", "steps", "env_steps", "error", "actions_sha256")


def test_ray_actors_match_local_workers(tmp_path):
    # The scripted expert: its success and step count depend on the simulation, so they must agree.
    worker = WorkerConfig(policy=PolicyConfig(kind="scripted"), inflight=1)
    cfg = EvalConfig(suite="libero_object", tasks="1", trials=2, workers=1, out=str(tmp_path / "local"),
                     worker=worker, progress=False)
    run_eval(cfg, make_worker=lambda wid: ThreadWorker(worker, wid), write_plots_files=False)
    local = sorted(read_jsonl(tmp_path / "local" / "episodes.jsonl"), key=lambda r: r["trial"])

    cmd = [sys.executable, "-m", "slotvla.cli", "eval", "--policy", "scripted", "--suite", "libero_object",
           "--tasks", "1", "--trials", "2", "--workers", "2", "--inflight", "1", "--ray", "local",
           "--out", str(tmp_path / "ray"), "--no-progress", "--no-plots", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout)
    ray = sorted(read_jsonl(tmp_path / "ray" / "episodes.jsonl"), key=lambda r: r["trial"])
    assert [{k: x[k] for k in KEYS} for x in ray] == [{k: x[k] for k in KEYS} for x in local]
    assert {x["worker"] for x in ray} == {0, 1}  # both actors ran an episode
    assert summary["overall"]["episodes"] == 2 and summary["overall"]["errors"] == 0
