"""The bare gRPC echo `slotvla bench` times beside the policy server: a real child process on loopback."""

from __future__ import annotations

import time

import grpc
import pytest
from slotvla_server.spawn import ServerStartError, spawned

from slotvla_bench.grpc_floor import METHOD, request_bytes


def test_the_floor_server_stays_busy_as_long_as_asked_and_answers_its_reply_size():
    with spawned("slotvla_bench.grpc_floor", "--reply-bytes", "100", timeout_s=60) as server:
        assert not METHOD.startswith("/slotvla.v1.")  # a benchmark's own service, not in the product's
        with grpc.insecure_channel(server.target) as channel:
            call = channel.unary_unary(METHOD)
            assert call(request_bytes(0.0, b""), timeout=30) == bytes(100)
            payload = bytes(50_000)  # a frame's worth: it travels, and is ignored
            t0 = time.perf_counter()
            answer = call(request_bytes(40.0, payload), timeout=30)
            took_ms = (time.perf_counter() - t0) * 1e3
        assert answer == bytes(100)
        assert took_ms >= 40.0
    assert server.process.returncode is not None


def test_a_negative_or_nan_busy_time_is_refused():
    with pytest.raises(ValueError, match="busy_ms"):
        request_bytes(-1.0, b"")
    with pytest.raises(ValueError, match="busy_ms"):
        request_bytes(float("nan"), b"")


def test_a_server_that_dies_before_it_is_ready_is_reported_with_its_log():
    with (
        pytest.raises(ServerStartError, match=r"python -m slotvla_bench\.grpc_floor exited with code 2") as err,
        spawned("slotvla_bench.grpc_floor", "--port", "not-a-port", timeout_s=60),
    ):
        pass
    assert "invalid int value: 'not-a-port'" in str(err.value)
