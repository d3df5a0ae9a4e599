"""`slotvla serve` as a real process: after SIGTERM the call in flight finishes, new calls get
UNAVAILABLE (with the drain's own message, so the server was still up), and the process exits 0."""

from __future__ import annotations

import signal
import threading
import time
from collections import Counter

import grpc
import numpy as np
import pytest
from slotvla_client import PolicyClient, PolicyError
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client.images import encode_observation
from slotvla_server.spawn import spawned_server


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from slotvla.cli import main

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return out


def test_sigterm_finishes_in_flight_calls_and_refuses_new_ones(checkpoint, tmp_path):
    flags = ("--max-delay-ms", "4000", "--grace-s", "30")
    with (
        spawned_server(checkpoint, *flags, metrics_port=-1) as server,
        PolicyClient(server.target, timeout_s=60) as client,
    ):
        proc, target = server.process, server.target
        info = client.model_info()
        s = info.image_size
        obs = ({c: np.zeros((s, s, 3), np.uint8) for c in info.cameras}, np.zeros(info.proprio_dim, np.float32))
        a = client.start_episode("open the drawer", seed=0)
        b = client.start_episode("close the drawer", seed=1)
        a.act(*obs)  # A was just answered, so B's next step waits for A in the batcher (up to 4 s)
        in_flight = client.transport.stub.Act.future(
            pb.ActRequest(episode_id=b.episode_id, step=0, observation=encode_observation(*obs)), timeout=60
        )
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.5)
        with PolicyClient(target, timeout_s=10, retries=0) as late:
            with pytest.raises(PolicyError) as err:
                late.start_episode("pick up the ketchup")
            assert err.value.code == grpc.StatusCode.UNAVAILABLE
            assert "shutting down" in err.value.details
        answer = in_flight.result(timeout=60)
        assert answer.step == 0 and len(answer.action.values) == info.action_dim
        assert proc.wait(timeout=60) == 0


def test_sigterm_with_eight_clients_stepping_gives_unavailable_only_and_exits_in_grace(checkpoint, tmp_path):
    """4 unary and 4 streamed clients step without pause through a SIGTERM: every call answers or is
    UNAVAILABLE (never CANCELLED), the log holds no traceback, and the process exits within --grace-s."""
    grace_s = 10.0
    flags = ("--grace-s", str(grace_s), "--max-delay-ms", "2")
    log_path = tmp_path / "server.log"
    with spawned_server(checkpoint, *flags, metrics_port=-1, log_path=log_path) as server:
        proc, target = server.process, server.target
        codes: list[str] = []
        lock = threading.Lock()
        stepping = threading.Barrier(9)

        def client(streamed: bool, seed: int) -> None:
            # As a retrying client does: after UNAVAILABLE try again at once, until the server is gone, so
            # that calls keep arriving through every phase of the drain.
            with PolicyClient(target, timeout_s=30, retries=0) as c:
                info = c.model_info()
                s = info.image_size
                images = {cam: np.zeros((s, s, 3), np.uint8) for cam in info.cameras}
                obs = (images, np.zeros(info.proprio_dim, np.float32))
                first = True
                while proc.poll() is None:
                    try:
                        ep = (c.stream_episode if streamed else c.start_episode)("open the drawer", seed=seed)
                        for _ in range(20):
                            ep.act(*obs)
                            with lock:
                                codes.append("OK")
                            if first:
                                first = False
                                stepping.wait(60)
                        ep.end()
                    except PolicyError as e:
                        with lock:
                            codes.append(e.code.name)
                        if e.code != grpc.StatusCode.UNAVAILABLE:
                            return
                        time.sleep(0.01)

        threads = [threading.Thread(target=client, args=(i % 2 == 1, i)) for i in range(8)]
        for t in threads:
            t.start()
        stepping.wait(120)  # all 8 have answered steps
        time.sleep(0.5)
        signalled = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(60)
        assert proc.wait(timeout=grace_s + 10) == 0
        took = time.monotonic() - signalled
    log = log_path.read_text()
    seen = Counter(codes)
    assert set(seen) == {"OK", "UNAVAILABLE"}, seen
    assert seen["UNAVAILABLE"] >= 8 and seen["OK"] > 8
    assert "Traceback" not in log and "CancelledError" not in log, log[-3000:]
    assert took < grace_s + 5.0
