"""The evaluator on real LIBERO envs: protocol (settle steps, limits, success), an env that raises, resume
after the run is killed. Physics only (no camera) wherever the policy needs none, to keep these short."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from slotvla_eval.backends import ThreadWorker
from slotvla_eval.config import EvalConfig, PolicyConfig, WorkerConfig
from slotvla_eval.results import read_jsonl
from slotvla_eval.runner import run_eval
from slotvla_eval.worker import default_env_factory

from slotvla.libero.protocol import SETTLE_STEPS

pytestmark = pytest.mark.sim


def _run(tmp_path, worker: WorkerConfig, trials: int, env_factory=default_env_factory, tasks="1"):
    cfg = EvalConfig(suite="libero_object", tasks=tasks, trials=trials, workers=1, out=str(tmp_path),
                     worker=worker, progress=False)
    summary = run_eval(cfg, make_worker=lambda wid: ThreadWorker(worker, wid, env_factory),
                       write_plots_files=False)
    return summary, read_jsonl(tmp_path / "episodes.jsonl")


def test_step_limit_and_settle_steps_with_zero_action(tmp_path):
    worker = WorkerConfig(policy=PolicyConfig(kind="zero"), inflight=2, max_policy_steps=12)
    summary, records = _run(tmp_path, worker, trials=2)
    assert [r["trial"] for r in sorted(records, key=lambda r: r["trial"])] == [0, 1]
    for r in records:
        assert r["error"] is None and r["success"] is False  # the dummy action never solves a task
        assert r["steps"] == 12 and r["env_steps"] == SETTLE_STEPS + 12
        assert len(r["latency_steps_ms"]) == 12
    assert summary["overall"]["success_rate"] == 0.0
    for name in ("summary.json", "summary.md", "run.json", "runs.jsonl"):
        assert (tmp_path / name).exists()


def test_success_comes_from_the_env_with_the_scripted_expert(tmp_path):
    worker = WorkerConfig(policy=PolicyConfig(kind="scripted"), inflight=1)
    summary, records = _run(tmp_path, worker, trials=1)
    (r,) = records
    # The episode ends at the step the env reports done, well before libero_object's 280-step limit.
    assert r["error"] is None and r["success"] is True and 0 < r["steps"] < 280
    assert summary["per_task"][r["task"]]["success_rate"] == 1.0


class _RaisingEnv:
    """A real env that raises once, at its `fail_at`-th step, as an unstable simulation would."""

    def __init__(self, env, fail_at: int):
        self.env, self.fail_at, self.n = env, fail_at, 0

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action):
        self.n += 1
        if self.n == self.fail_at:
            raise RuntimeError("simulated MuJoCo instability")
        return self.env.step(action)


def test_env_that_raises_marks_an_error_and_is_retried(tmp_path):
    made = []

    def factory(task, cameras, size):
        env = default_env_factory(task, cameras, size)
        made.append(env)
        return _RaisingEnv(env, fail_at=15) if len(made) == 1 else env

    worker = WorkerConfig(policy=PolicyConfig(kind="zero"), inflight=1, max_policy_steps=10)
    summary, records = _run(tmp_path, worker, trials=1, env_factory=factory)
    first, retry = records
    assert first["attempt"] == 0 and first["error"].startswith("env raised: RuntimeError: simulated")
    assert retry["attempt"] == 1 and retry["error"] is None and retry["steps"] == 10
    assert len(made) == 2  # the env that raised was not reused
    assert summary["overall"]["errors"] == 0 and summary["overall"]["episodes"] == 1


def test_killed_run_resumes_without_repeating_or_losing_episodes(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "slotvla.cli", "eval", "--policy", "zero", "--cameras", "",
           "--suite", "libero_object", "--tasks", "1", "--trials", "4", "--workers", "1", "--inflight", "1",
           "--max-steps", "60", "--out", str(out), "--no-progress", "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    log = out / "episodes.jsonl"
    try:
        give_up = time.monotonic() + 240
        while not (log.exists() and len(read_jsonl(log)) >= 1):
            assert proc.poll() is None and time.monotonic() < give_up, "the run ended or stalled"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the run and its worker, mid-episode
        proc.wait()
    before = read_jsonl(log)
    assert 1 <= len(before) < 4
    r = subprocess.run([*cmd, "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)
    after = read_jsonl(log)
    assert after[: len(before)] == before
    assert sorted(x["trial"] for x in after) == [0, 1, 2, 3]  # each episode exactly once
    assert summary["overall"]["episodes"] == 4 and summary["complete"]
    # the killed invocation left no run record; the one that finished counts its worker's CPU time
    assert len(read_jsonl(out / "runs.jsonl")) == 1 and summary["overall"]["cpu_s"] > 0


def test_a_run_stopped_by_sigterm_records_its_cost_and_resumes(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "slotvla.cli", "eval", "--policy", "zero", "--cameras", "",
           "--suite", "libero_object", "--tasks", "1", "--trials", "4", "--workers", "1", "--inflight", "1",
           "--max-steps", "60", "--out", str(out), "--no-progress", "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    log = out / "episodes.jsonl"
    give_up = time.monotonic() + 240
    while not (log.exists() and len(read_jsonl(log)) >= 1):
        assert proc.poll() is None and time.monotonic() < give_up, "the run ended or stalled"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)  # as `timeout` stops a chunk: the evaluator and its worker at once
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "stopped by SIGTERM" in err and "the same command resumes it" in err
    stopped = read_jsonl(out / "runs.jsonl")  # the cut-short chunk's cost is kept, with what it finished
    logged = len(read_jsonl(log))  # (a signal between an episode's log line and its count: one fewer)
    assert len(stopped) == 1 and stopped[0]["cpu_s"] > 0 and logged - 1 <= stopped[0]["episodes"] <= logged
    r = subprocess.run([*cmd, "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)
    assert sorted(x["trial"] for x in read_jsonl(log)) == [0, 1, 2, 3] and summary["complete"]
    runs = read_jsonl(out / "runs.jsonl")
    assert len(runs) == 2 and summary["overall"]["cpu_s"] == pytest.approx(sum(x["cpu_s"] for x in runs), abs=0.2)


def test_crashed_worker_process_is_replaced_and_its_episode_retried(tmp_path):
    import threading

    from slotvla_eval.backends import ProcessWorker

    worker = WorkerConfig(policy=PolicyConfig(kind="zero"), inflight=1, max_policy_steps=60)
    handles = []

    def make(wid):
        handles.append(ProcessWorker(worker, wid))
        return handles[-1]

    def kill_after_first_episode():
        log = tmp_path / "episodes.jsonl"
        give_up = time.monotonic() + 240
        while not (log.exists() and read_jsonl(log)) and time.monotonic() < give_up:
            time.sleep(0.1)
        os.kill(handles[0].process.pid, signal.SIGKILL)  # mid-way through its second episode

    killer = threading.Thread(target=kill_after_first_episode, daemon=True)
    killer.start()
    cfg = EvalConfig(suite="libero_object", tasks="1", trials=3, workers=1, out=str(tmp_path), worker=worker,
                     progress=False)
    summary = run_eval(cfg, make_worker=make, write_plots_files=False)
    killer.join()
    records = read_jsonl(tmp_path / "episodes.jsonl")
    crashed = [r for r in records if r["error"]]
    assert len(crashed) == 1 and crashed[0]["error"].startswith("worker crashed: worker process exited")
    assert crashed[0]["attempt"] == 0 and len(handles) == 2
    assert summary["overall"]["episodes"] == 3 and summary["overall"]["errors"] == 0
