"""The evaluator against a live `slotvla serve` (fresh tiny ORC checkpoint): tokens and latency are
reported, and an episode whose server went away mid-episode is restarted from its initial state."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from typing import ClassVar

import pytest
from slotvla_eval.backends import ThreadWorker
from slotvla_eval.config import EvalConfig, PolicyConfig, WorkerConfig
from slotvla_eval.results import read_jsonl
from slotvla_eval.runner import run_eval
from slotvla_eval.worker import default_env_factory

pytestmark = pytest.mark.sim


class _Server:
    """`slotvla serve` in a child process; `restart()` kills it and starts a new one on the same port."""

    def __init__(self, checkpoint, folder):
        self.checkpoint, self.folder, self.port, self.proc = checkpoint, folder, 0, None

    def start(self):
        ready = self.folder / f"ready-{time.monotonic_ns()}.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "slotvla.cli", "serve", "--checkpoint", str(self.checkpoint),
             "--port", str(self.port), "--metrics-port", "-1", "--ready-file", str(ready), "--no-warmup"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        give_up = time.monotonic() + 180
        while not ready.exists():
            assert self.proc.poll() is None and time.monotonic() < give_up, "server did not start"
            time.sleep(0.2)
        self.port = json.loads(ready.read_text())["port"]

    def stop(self):
        self.proc.kill()  # as a crash would: no draining, every session is lost
        self.proc.wait()

    def restart(self):
        self.stop()
        self.start()

    def rolling_restart(self):
        """As a deploy does: SIGTERM (the server drains and exits), then a new one on the same port."""
        self.proc.send_signal(signal.SIGTERM)
        assert self.proc.wait(timeout=60) == 0
        self.start()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("served")
    subprocess.run([sys.executable, "-m", "slotvla.cli", "init", "--variant", "orc", "--preset", "tiny",
                    "--out", str(d / "ckpt")], check=True, capture_output=True, timeout=300)
    srv = _Server(d / "ckpt", d)
    srv.start()
    yield srv
    srv.stop()


class _RestartingEnv:
    """A real env that restarts the server once, synchronously, at its `at`-th step."""

    def __init__(self, env, at, server):
        self.env, self.at, self.server, self.n = env, at, server, 0

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action):
        self.n += 1
        if self.n == self.at:
            self.server.restart()
        return self.env.step(action)


def test_lost_server_session_restarts_the_episode(server, tmp_path):
    factory = lambda task, cams, size: _RestartingEnv(default_env_factory(task, cams, size), 15, server)  # noqa: E731
    policy = PolicyConfig(kind="served", target=f"127.0.0.1:{server.port}", deadline_s=20.0)
    worker = WorkerConfig(policy=policy, inflight=1, max_policy_steps=12)
    cfg = EvalConfig(suite="libero_goal", tasks="1", trials=1, workers=1, out=str(tmp_path), worker=worker,
                     progress=False)
    summary = run_eval(cfg, make_worker=lambda wid: ThreadWorker(worker, wid, factory), write_plots_files=False)
    (r,) = read_jsonl(tmp_path / "episodes.jsonl")
    # 10 settle + 5 policy steps, server lost, then a whole episode again from the initial state.
    assert r["error"] is None and r["restarted"] == 1
    assert r["steps"] == 12 and r["env_steps"] == 15 + 10 + 12
    assert r["visual_tokens_per_step"] > 0 and r["policy_latency_ms"]["p50"] > 0
    assert summary["overall"]["restarted"] == 1 and summary["overall"]["errors"] == 0
    assert summary["policy"]["variant"] == "orc" and summary["policy"]["cameras"]


def test_one_workers_episodes_reach_the_server_together_and_share_its_model_steps(server, tmp_path):
    # Two episodes in flight on one worker: each sweep steps both envs, then sends both requests at once,
    # so the server batches them. Sent one per env step, they would arrive a render apart (batch 1).
    policy = PolicyConfig(kind="served", target=f"127.0.0.1:{server.port}", deadline_s=20.0)
    worker = WorkerConfig(policy=policy, inflight=2, max_policy_steps=10)
    cfg = EvalConfig(suite="libero_goal", tasks="1", trials=2, workers=1, out=str(tmp_path), worker=worker,
                     progress=False)
    summary = run_eval(cfg, make_worker=lambda wid: ThreadWorker(worker, wid, default_env_factory),
                       write_plots_files=False)
    records = read_jsonl(tmp_path / "episodes.jsonl")
    assert [r["error"] for r in records] == [None, None] and [r["steps"] for r in records] == [10, 10]
    assert summary["overall"]["mean_batch_size"] >= 1.5
    assert all(1 <= r["mean_batch_size"] <= 2 for r in records)


class _RollingRestartEnv(_RestartingEnv):
    """A real env that, at its `at`-th step, starts a rolling restart of the server in the background
    while every episode goes on stepping."""

    restarts: ClassVar[list[threading.Thread]] = []

    def step(self, action):
        self.n += 1
        if self.n == self.at and not self.restarts:
            self.restarts.append(threading.Thread(target=self.server.rolling_restart))
            self.restarts[0].start()
        return self.env.step(action)


def test_a_rolling_restart_mid_run_records_every_episode_once_without_errors(server, tmp_path):
    factory = lambda task, cams, size: _RollingRestartEnv(default_env_factory(task, cams, size), 14, server)  # noqa: E731
    policy = PolicyConfig(kind="served", target=f"127.0.0.1:{server.port}", deadline_s=20.0, server_wait_s=120.0)
    worker = WorkerConfig(policy=policy, inflight=2, max_policy_steps=10)
    cfg = EvalConfig(suite="libero_goal", tasks="1", trials=3, workers=1, out=str(tmp_path), worker=worker,
                     progress=False)
    summary = run_eval(cfg, make_worker=lambda wid: ThreadWorker(worker, wid, factory), write_plots_files=False)
    _RollingRestartEnv.restarts[0].join(120)
    records = read_jsonl(tmp_path / "episodes.jsonl")
    assert sorted(r["trial"] for r in records) == [0, 1, 2]  # each episode recorded exactly once
    assert all(r["error"] is None and r["steps"] == 10 for r in records), records
    assert sum(r["restarted"] for r in records) >= 1  # the restart did land mid-episode
    assert summary["overall"]["errors"] == 0


def test_a_folder_resumes_against_the_same_checkpoint_on_a_new_port_but_not_another_checkpoint(server, tmp_path):
    def cfg(port: int, trials: int) -> EvalConfig:
        policy = PolicyConfig(kind="served", target=f"127.0.0.1:{port}", deadline_s=20.0)
        worker = WorkerConfig(policy=policy, inflight=1, max_policy_steps=3)
        return EvalConfig(suite="libero_goal", tasks="1", trials=trials, workers=1, out=str(tmp_path / "out"),
                          worker=worker, progress=False)

    def run(c: EvalConfig) -> dict:
        return run_eval(c, make_worker=lambda wid: ThreadWorker(c.worker, wid, default_env_factory),
                        write_plots_files=False)

    run(cfg(server.port, 1))
    again = _Server(server.checkpoint, tmp_path)  # the same checkpoint, served on another free port
    again.start()
    try:
        assert again.port != server.port
        summary = run(cfg(again.port, 2))
    finally:
        again.stop()
    assert [r["trial"] for r in read_jsonl(tmp_path / "out" / "episodes.jsonl")] == [0, 1]
    assert summary["overall"]["episodes"] == 2 and summary["runs"] == 2

    subprocess.run([sys.executable, "-m", "slotvla.cli", "init", "--variant", "orc", "--preset", "tiny", "--seed", "7",
                    "--out", str(tmp_path / "other")], check=True, capture_output=True, timeout=300)
    other = _Server(tmp_path / "other", tmp_path)
    other.start()
    try:
        with pytest.raises(ValueError, match="model: 'sha256:"):
            run(cfg(other.port, 3))
    finally:
        other.stop()
