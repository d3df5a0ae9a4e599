"""Named clients (`tokens_file`) over real gRPC: an episode belongs to the client that started it; to
every other client it does not exist (NOT_FOUND, worded as for an id never used), and episode ids are
scoped per client. The metrics port binds to the gRPC host unless told otherwise."""

from __future__ import annotations

import json
import urllib.request

import grpc
import numpy as np
import psutil
import pytest
from slotvla_client import PolicyClient, PolicyError
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

TOKENS = {"alice": "alice-token-0123456789", "bob": "bob-token-0123456789ab"}


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


@pytest.fixture(scope="module")
def server(policy, tmp_path_factory):
    tokens = tmp_path_factory.mktemp("tokens") / "tokens.json"
    tokens.write_text(json.dumps(TOKENS))
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=0, tokens_file=tokens, warmup=False)
    with ServerThread(policy, settings) as srv:
        yield srv


def _obs(policy):
    s = policy.spec.image_size
    return {c: np.zeros((s, s, 3), np.uint8) for c in policy.spec.cameras}, np.zeros(8, np.float32)


def _error(fn) -> PolicyError:
    with pytest.raises(PolicyError) as err:
        fn()
    return err.value


def test_another_client_cannot_see_act_on_or_end_an_episode(server, policy):
    with (
        PolicyClient(server.target, token=TOKENS["alice"], timeout_s=30, retries=0) as alice,
        PolicyClient(server.target, token=TOKENS["bob"], timeout_s=30, retries=0) as bob,
    ):
        mine = alice.start_episode("open the drawer", seed=0, episode_id="job-7")
        mine.act(*_obs(policy))
        theirs = bob.start_episode("open the drawer", seed=0, episode_id="never-used")
        theirs.end()
        stolen = bob.start_episode("open the drawer", seed=0, episode_id="job-8")
        stolen.episode_id = "job-7"  # bob addresses alice's episode by its id
        stolen.step = 1
        act = _error(lambda: stolen.act(*_obs(policy)))
        unknown = _error(lambda: bob.transport.call("EndEpisode", _end("never-used")))
        end = _error(lambda: bob.transport.call("EndEpisode", _end("job-7")))
        assert act.code == end.code == unknown.code == grpc.StatusCode.NOT_FOUND
        assert end.details.replace("job-7", "never-used") == unknown.details  # indistinguishable
        streamed = bob.stream_episode("open the drawer", seed=0, episode_id="job-9")
        streamed.episode_id = "job-7"
        assert _error(lambda: streamed.act(*_obs(policy))).code == grpc.StatusCode.NOT_FOUND
        # alice's episode went on untouched, and bob can use the same id for an episode of his own
        assert mine.act(*_obs(policy)).step == 1
        with bob.start_episode("close the drawer", seed=3, episode_id="job-7") as his:
            assert his.act(*_obs(policy)).step == 0
        # ALREADY_EXISTS only within one client
        err = _error(lambda: alice.start_episode("close the drawer", seed=3, episode_id="job-7"))
        assert err.code == grpc.StatusCode.ALREADY_EXISTS
        assert mine.end() == 2


def _end(episode_id):
    from slotvla_client._proto import policy_pb2 as pb

    return pb.EndEpisodeRequest(episode_id=episode_id)


def test_metrics_listen_on_the_grpc_host_only(server):
    port = server.server.metrics_port
    listening = [c.laddr for c in psutil.Process().net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
    assert [a.ip for a in listening if a.port == port] == ["127.0.0.1"]
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    assert "slotvla_requests_total" in text
