"""The served policy driver against a live server: a job's retry ends what its earlier attempt left open
on the server (a killed worker's episode), and episode ids are the job's, the same in any worker."""

from __future__ import annotations

import numpy as np
import pytest
from slotvla_client import PolicyClient
from slotvla_eval.config import PolicyConfig
from slotvla_eval.jobs import plan_jobs
from slotvla_eval.policies import ServedDriver
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

from slotvla.libero.env import suite_tasks


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, warmup=False)
    with ServerThread(SlotVLAPolicy.from_checkpoint(out), settings) as srv:
        yield srv


def test_a_retried_job_ends_the_episode_its_killed_worker_left_open(server):
    from dataclasses import replace

    job = replace(plan_jobs(suite_tasks("libero_goal")[:1], [1], trials=1, base_seed=0)[0], run="r1")
    # The first attempt's worker stepped its episode 3 times, then was killed without ending it.
    with PolicyClient(server.target, timeout_s=30) as dead_worker:
        info = dead_worker.model_info()
        left_open = dead_worker.start_episode(job.task.instruction, seed=job.seed, episode_id=job.episode_id())
        s = info.image_size
        for _ in range(3):
            left_open.act({c: np.zeros((s, s, 3), np.uint8) for c in info.cameras}, np.zeros(8, np.float32))
    assert len(server.server.store) == 1
    driver = ServedDriver(PolicyConfig(kind="served", target=server.target, deadline_s=30.0))
    try:
        retry = replace(job, attempt=1)
        episode = driver.start(retry, env=None, obs=None)
        assert episode.episode.episode_id == retry.episode_id() != job.episode_id()
        assert not server.server.store.has(job.episode_id())  # the inherited episode was ended
        assert len(server.server.store) == 1
        episode.close()
        assert len(server.server.store) == 0
    finally:
        driver.close()


def test_the_summarys_policy_block_records_the_ablation_settings_the_server_reports(tmp_path):
    """`eval-table --layout ablations` tells runs apart by these fields, so they come from ModelInfo."""
    from slotvla_eval.worker import policy_summary

    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, warmup=False)
    flags = {"default": [], "ablated": ["--slots", "16", "--relation-queries", "16", "--no-filter", "--no-carryover"]}
    blocks = {}
    for name, extra in flags.items():
        out = tmp_path / name
        assert main(["init", "--variant", "orc", "--preset", "tiny", *extra, "--out", str(out)]) == 0
        with ServerThread(SlotVLAPolicy.from_checkpoint(out), settings) as srv:
            driver = ServedDriver(PolicyConfig(kind="served", target=srv.target, deadline_s=20.0))
            try:
                blocks[name] = policy_summary(driver)
            finally:
                driver.close()
    d, a = blocks["default"], blocks["ablated"]
    assert (d["slots"], d["slot_filter"], d["slot_carryover"], d["object_tokens"]) == (24, True, True, 4)
    assert (a["slots"], a["slot_filter"], a["slot_carryover"], a["object_tokens"]) == (16, False, False, 16)
    assert a["relation_tokens"] == 16 and a["visual_tokens_per_step"] == 32


def test_a_finished_folder_evaluated_again_records_the_servers_model_info_without_running_an_episode(server,
                                                                                                   tmp_path):
    """How a summary written before ModelInfo carried the ablation settings gets them: run it again."""
    import json

    from slotvla_eval.config import EvalConfig, WorkerConfig
    from slotvla_eval.results import EpisodeLog
    from slotvla_eval.runner import run_eval

    from slotvla.libero.env import parse_task_list

    (task,) = parse_task_list("libero_goal", "1")
    EpisodeLog(tmp_path).append({"suite": "libero_goal", "task": task.name, "task_num": 1, "trial": 0, "seed": 0,
                                 "attempt": 0, "success": True, "steps": 5, "env_steps": 15, "error": None,
                                 "restarted": 0, "wall_s": 1.0, "visual_tokens_per_step": 28.0,
                                 "latency_steps_ms": [1.0] * 5, "worker": 0})
    (tmp_path / "summary.json").write_text(json.dumps({"policy": {"label": "old", "variant": "orc"}}))
    policy = PolicyConfig(kind="served", target=server.target, label="orc_tiny", deadline_s=20.0)
    cfg = EvalConfig(suite="libero_goal", tasks="1", trials=1, workers=1, out=str(tmp_path),
                     worker=WorkerConfig(policy=policy), progress=False)

    def no_worker(wid):
        raise AssertionError("a finished folder starts no worker")

    summary = run_eval(cfg, make_worker=no_worker, write_plots_files=False)
    assert summary["overall"]["successes"] == 1 and summary["policy"]["label"] == "orc_tiny"
    assert (summary["policy"]["slots"], summary["policy"]["slot_filter"], summary["policy"]["slot_carryover"]) == (
        24, True, True)
