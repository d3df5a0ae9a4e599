"""slotvla_bench.action_cost times env steps under a checkpoint's own actions against the zero action."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = [sys.executable, "-m", "slotvla_bench.action_cost"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*SCRIPT, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.mark.sim
def test_the_policy_is_not_timed_and_a_replay_ends_where_the_closed_loop_did():
    from slotvla.libero.env import initial_states, make_env, parse_task_list
    from slotvla.libero.process_setup import prepare_libero_process
    from slotvla_bench.action_cost import _episode_cpu_ms

    prepare_libero_process()
    task = parse_task_list("libero_object", "1")[0]
    init = initial_states(task)[0]
    env = make_env(task, cameras=(), image_size=128)
    try:
        def slow_policy(obs):
            start = time.process_time()
            while time.process_time() - start < 0.15:  # a policy far slower than a physics step
                pass
            return np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0, -1.0])

        closed_ms, taken, closed_end = _episode_cpu_ms(env, init, 0, [slow_policy] * 4)
        replay_ms, replayed, replay_end = _episode_cpu_ms(env, init, 0, taken)
    finally:
        env.close()
    assert len(taken) == 4 and all(np.array_equal(a, b) for a, b in zip(taken, replayed, strict=True))
    assert closed_ms < 100 and replay_ms < 100  # 150 ms of policy per step would show if it were timed
    assert np.array_equal(closed_end, replay_end)


@pytest.mark.sim
def test_the_report_compares_both_ways_and_the_replays_reproduce_the_trajectory():
    out = run("--trials", "1", "--steps", "3")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.splitlines()[-1])
    assert report["task"] == "pick_up_the_alphabet_soup_and_place_it_in_the_basket"
    assert report["cameras"] == ["agentview"] and report["steps"] == 3
    (row,) = report["each_trial_ms"]
    assert len(row) == len(report["each_trial_columns"]) == 5 and min(row) > 0
    assert report["replay_state_max_abs_diff"] == 0.0


def test_bad_counts_are_refused_naming_both_flags():
    out = run("--trials", "0")
    assert out.returncode == 2 and "--trials 0 and --steps 60 must both be >= 1" in out.stderr
