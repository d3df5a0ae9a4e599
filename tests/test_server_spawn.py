"""`spawned_server`: a real `slotvla serve` child on the committed tiny checkpoint is SERVING when the
context manager yields it and gone after; one that cannot start is reported with the checkpoint and its log."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from slotvla_client import PolicyClient
from slotvla_server.healthcheck import check
from slotvla_server.spawn import ServerStartError, spawned_server

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "slotvla-orc-tiny"


def test_the_spawned_server_is_serving_inside_and_drained_after():
    with spawned_server(CHECKPOINT, "--no-warmup") as server:
        assert check(server.target) == "SERVING"
        assert server.ready["port"] == server.port and server.pid == server.process.pid
        assert server.metrics_port is not None and server.metrics_port > 0
        with PolicyClient(server.target, timeout_s=60) as client:
            assert client.model_info().variant == "orc"
    # SIGTERM: a graceful drain, exit code 0
    assert server.process.returncode == 0


def test_metrics_can_be_off_and_a_server_stopped_by_its_user_is_left_alone(tmp_path):
    log = tmp_path / "serve.log"
    with spawned_server(CHECKPOINT, "--no-warmup", metrics_port=-1, log_path=log) as server:
        assert server.metrics_port is None and server.log_path == log
        server.process.send_signal(signal.SIGTERM)
        assert server.process.wait(60) == 0
    assert log.read_text()  # the server's log stays where it was asked to go


def test_a_checkpoint_that_is_not_there_is_named_with_the_servers_last_log_lines(tmp_path):
    missing = tmp_path / "no-such-checkpoint"
    with pytest.raises(ServerStartError) as err, spawned_server(missing, timeout_s=120):
        pass
    message = str(err.value)
    assert f"slotvla serve --checkpoint {missing} exited with code 2 before it was serving" in message
    assert "the last lines of its log" in message and str(missing) in message.split("log (", 1)[1]
