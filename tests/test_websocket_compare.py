"""slotvla_bench.websocket_compare: the websocket baseline serves the same policy, and the comparison
reports every server at every load."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from slotvla_bench import websocket_compare


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from slotvla.cli import main

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return out


def test_the_websocket_baseline_answers_what_the_policy_answers_in_process(checkpoint):
    from slotvla_server.spawn import spawned
    from websockets.sync.client import connect

    from slotvla.policy import SlotVLAPolicy

    policy = SlotVLAPolicy.from_checkpoint(checkpoint)
    spec = policy.spec
    rng = np.random.default_rng(3)
    shape = (len(spec.cameras), spec.image_size, spec.image_size, 3)  # (n_cameras, H, W, 3)
    frames = [rng.integers(0, 256, shape, np.uint8) for _ in range(3)]
    proprio = np.zeros(spec.proprio_dim, np.float32)
    state, expected = policy.new_episode("open the drawer", 7), []
    for images in frames:
        r = policy.step([state], images[None], proprio[None])
        state = r.states[0]
        expected.append(r.actions[0])

    with (
        spawned("slotvla_bench.websocket_server", "--checkpoint", str(checkpoint), "--port", "0") as server,
        connect(f"ws://127.0.0.1:{server.port}") as ws,
    ):
        ws.send(msgpack.packb({"instruction": "open the drawer", "seed": 7}))
        got = []
        for images in frames:
            ws.send(msgpack.packb({"image": images.tobytes(), "proprio": proprio.tobytes()}))
            got.append(np.frombuffer(msgpack.unpackb(ws.recv())["action"], np.float32))
    np.testing.assert_array_equal(np.stack(got), np.stack(expected))


def test_the_comparison_reports_each_server_at_each_load(checkpoint):
    r = websocket_compare.compare(str(checkpoint), [1, 2], steps=3, rounds=1, log=lambda m: None)
    assert set(r["clients"]) == {"1", "2"} and r["steps"] == 3
    for row in r["clients"].values():
        for name in ("websocket", "slotvla_unary", "slotvla_streamed"):
            assert row[name]["calls_per_s"] > 0 and row[name]["latency_ms_p50"] > 0
            # each call's round trip holds the server's step, so neither p50 can exceed the round trip's
            assert 0 < row[name]["server_step_ms_p50"] <= row[name]["latency_ms_p50"]
            assert 0 <= row[name]["around_step_ms_p50"] <= row[name]["latency_ms_p50"]
        assert row["unary_over_websocket"] == pytest.approx(
            row["slotvla_unary"]["calls_per_s"] / row["websocket"]["calls_per_s"], abs=0.01
        )
