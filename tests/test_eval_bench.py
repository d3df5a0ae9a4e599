"""The benchmark's steady-state rate leaves out env creation and the ragged tail."""

from __future__ import annotations

import pytest

from slotvla_bench.eval_throughput import steady_rate


def _ep(worker, start, end, steps):
    return {"worker": worker, "started_at": start, "ended_at": end, "env_steps": steps}


def test_steady_rate_counts_only_the_window_where_all_workers_run_warm():
    records = [
        # worker 0: its first episode began before a slow env creation (0-10 s), then 10 steps/s
        _ep(0, 0.0, 20.0, 100), _ep(0, 20.0, 30.0, 100), _ep(0, 30.0, 40.0, 100),
        # worker 1 starts late, 5 steps/s, and finishes late (the tail)
        _ep(1, 5.0, 25.0, 100), _ep(1, 25.0, 45.0, 100), _ep(1, 45.0, 65.0, 100),
    ]
    # window: from the later second start (25 s) to the earlier last end (40 s)
    # worker 0: ep(20-30) counts 50 of its 100 steps, ep(30-40) all 100
    # worker 1: ep(5-25) 0, ep(25-45) 100 * 15/20 = 75
    assert steady_rate(records, skip_first=1) == pytest.approx((150 + 75) / 15)


def test_steady_rate_refuses_a_run_too_short_to_measure():
    with pytest.raises(ValueError, match="raise --trials"):
        steady_rate([_ep(0, 0.0, 10.0, 50), _ep(1, 0.0, 10.0, 50)], skip_first=1)


def test_the_server_it_starts_listens_on_loopback_only(tmp_path):
    import psutil

    from slotvla.cli import main
    from slotvla_bench.commands.eval_bench import _server

    ckpt = tmp_path / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(ckpt)]) == 0
    with _server(str(ckpt)) as server:
        target, port = server.target, server.port
        listening = [c.laddr for c in psutil.net_connections("tcp") if c.status == "LISTEN" and c.laddr.port == port]
    # gRPC may listen on an IPv6 socket, where IPv4 loopback reads ::ffff:127.0.0.1
    assert target.startswith("127.0.0.1:") and [a.ip.removeprefix("::ffff:") for a in listening] == ["127.0.0.1"]
