"""A scrape of the Prometheus endpoint matches the calls made (real server, real gRPC, real HTTP)."""

from __future__ import annotations

import urllib.request

import grpc
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families
from slotvla_client import PolicyClient, PolicyError
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client.images import encode_observation
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings
from slotvla_server.torch_threads import usable_cores


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


def scrape(port: int) -> dict[tuple[str, tuple], float]:
    """{(sample name, sorted labels): value} from /metrics."""
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    out = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            out[(sample.name, tuple(sorted(sample.labels.items())))] = sample.value
    return out


def test_scrape_matches_the_calls_made(policy):
    s = policy.spec.image_size
    obs = ({c: np.zeros((s, s, 3), np.uint8) for c in policy.spec.cameras}, np.zeros(8, np.float32))
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=0, metrics_host="127.0.0.1")
    with ServerThread(policy, settings) as srv, PolicyClient(srv.target, timeout_s=30) as client:
        port = srv.server.metrics_port
        before = scrape(port)
        assert before[("slotvla_live_episodes", ())] == 0
        assert before[("slotvla_act_latency_seconds_count", ())] == 0

        a = client.start_episode("open the drawer", seed=0)
        b = client.start_episode("close the drawer", seed=1)
        for _ in range(3):
            a.act(*obs)
            b.act(*obs)
        request = pb.ActRequest(episode_id=a.episode_id, step=2, observation=encode_observation(*obs))
        replay = client.transport.stub.Act(request)
        assert replay.replayed
        a.step = 7
        with pytest.raises(PolicyError) as err:
            a.act(*obs)
        assert err.value.code == grpc.StatusCode.FAILED_PRECONDITION
        b.end()

        m = scrape(port)
        assert m[("slotvla_requests_total", (("method", "StartEpisode"),))] == 2
        assert m[("slotvla_requests_total", (("method", "Act"),))] == 8  # 6 steps, 1 replay, 1 error
        assert m[("slotvla_requests_total", (("method", "EndEpisode"),))] == 1
        assert m[("slotvla_errors_total", (("code", "FAILED_PRECONDITION"), ("method", "Act")))] == 1
        assert m[("slotvla_replays_total", ())] == 1
        for name in ("slotvla_act_latency_seconds", "slotvla_act_queue_seconds", "slotvla_act_inference_seconds"):
            assert m[(f"{name}_count", ())] == 6, name
        assert m[("slotvla_batch_size_sum", ())] == 6  # every computed step sits in exactly one batch
        assert 3 <= m[("slotvla_batch_size_count", ())] <= 6
        # every model step is counted once, under the thread count the server's plan gave it
        by_threads = {dict(labels)["threads"]: v for (name, labels), v in m.items()
                      if name == "slotvla_model_step_seconds_count"}
        # (fewer than all cores where other processes keep some busy: ThreadPlan.apply)
        assert by_threads and all(1 <= int(t) <= usable_cores() for t in by_threads)
        assert sum(by_threads.values()) == m[("slotvla_batch_size_count", ())]
        tokens = policy.spec.visual_tokens_per_step
        assert m[("slotvla_visual_tokens_per_step_sum", ())] == 6 * tokens
        assert m[("slotvla_live_episodes", ())] == 1
        assert m[("slotvla_episode_state_bytes", ())] >= srv.server.store.get(a.episode_id).state.nbytes() > 0
        assert m[("slotvla_evictions_total", ())] == 0
        assert m[("process_resident_memory_bytes", ())] > 0
        a.end()
        assert scrape(port)[("slotvla_live_episodes", ())] == 0


def test_a_fixed_thread_count_labels_every_model_step(policy):
    import torch

    threads_before = torch.get_num_threads()  # the server sets torch's count; give it back to later tests
    s = policy.spec.image_size
    obs = ({c: np.zeros((s, s, 3), np.uint8) for c in policy.spec.cameras}, np.zeros(8, np.float32))
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=0, metrics_host="127.0.0.1", torch_threads=1,
                              warmup=False)
    try:
        with ServerThread(policy, settings) as srv, PolicyClient(srv.target, timeout_s=30) as client:
            with client.start_episode("open the drawer", seed=0) as ep:
                for _ in range(2):
                    ep.act(*obs)
            m = scrape(srv.server.metrics_port)
    finally:
        torch.set_num_threads(threads_before)
    counts = {dict(labels)["threads"]: v for (name, labels), v in m.items()
              if name == "slotvla_model_step_seconds_count"}
    assert counts == {"1": 2}
