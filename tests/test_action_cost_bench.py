"""slotvla_bench.action_cost times env steps under a checkpoint's own actions against the zero action."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = [sys.executable, "-m", "slotvla_bench.action_cost"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*SCRIPT, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.mark.sim
def test_each_trial_is_timed_both_ways_with_and_without_rendering():
    out = run("--trials", "1", "--steps", "3")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.splitlines()[-1])
    assert report["task"] == "pick_up_the_alphabet_soup_and_place_it_in_the_basket"
    assert report["cameras"] == ["agentview"] and report["steps"] == 3
    (row,) = report["each_trial_ms"]
    assert len(row) == 4 and min(row) > 0
    # a step that renders costs more than the same step without a camera
    assert report["zero_env_step_cpu_ms"] > report["zero_physics_step_cpu_ms"]
    assert report["policy_env_step_cpu_ms"] > report["policy_physics_step_cpu_ms"]
    assert report["served_ratio_ceiling"] == pytest.approx(
        report["zero_env_step_cpu_ms"] / report["policy_env_step_cpu_ms"], abs=2e-3)


def test_bad_counts_are_refused_naming_both_flags():
    out = run("--trials", "0")
    assert out.returncode == 2 and "--trials 0 and --steps 60 must both be >= 1" in out.stderr
