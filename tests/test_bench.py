"""`slotvla bench` end to end on a tiny run: it starts a real server, drives it over gRPC, steps the same
checkpoint in-process, and writes one JSON object with the keys it documents (values not timed)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from slotvla_client.results import ActResult

from slotvla_bench.cpu_affinity import available_cpus
from slotvla_bench.pairwise import FloorPair, Pair, interleaved_summary
from slotvla_bench.serving import BenchConfig, _batches_used
from slotvla_bench.stats import percentiles


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from slotvla.cli import main

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("rpc", ["Act", "StreamEpisode"])
def test_bench_writes_the_documented_json(checkpoint, tmp_path, rpc):
    from slotvla.cli import main

    out = tmp_path / "bench.json"
    argv = ["bench", "--checkpoint", str(checkpoint), "--episodes", "3", "--steps", "4", "--warmup-steps", "1",
            "--max-delay-ms", "20", "--idle-episodes", "5", "--json", str(out)]  # fmt: skip
    if rpc == "StreamEpisode":
        argv.append("--stream")
    assert main(argv) == 0
    r = json.loads(out.read_text())
    for key in ("episodes", "steps", "latency_ms", "throughput_steps_per_s", "inprocess_throughput_steps_per_s",
                "serving_efficiency", "inprocess_latency_ms_p50", "mean_batch_size", "visual_tokens_per_step",
                "gflops_per_step", "server_step_ms_p50", "inprocess_step_ms_p50"):  # fmt: skip
        assert key in r, key
    assert r["server_step_ms_p50"] > 0 and r["inprocess_step_ms_p50"] > 0
    # three episodes (with --stream each on its own StreamEpisode call), batched together by the server
    assert (r["episodes"], r["steps"], r["total_steps"], r["rpc"]) == (3, 4, 12, rpc)
    assert r["latency_ms"]["p50"] <= r["latency_ms"]["p90"] <= r["latency_ms"]["p99"]
    assert 0 < r["overhead_ms"]["p50"] < r["latency_ms"]["p50"]
    assert 1 <= r["mean_batch_size"] <= 3
    assert r["serving_efficiency"] == pytest.approx(
        r["throughput_steps_per_s"] / r["inprocess_throughput_steps_per_s"], rel=0.01
    )
    assert r["visual_tokens_per_step"] == 28 and r["gflops_per_step"] > 0 and r["variant"] == "orc"
    assert r["idle_memory"]["idle_episodes"] == 5 and r["idle_memory"]["rss_after_mb"] > 0
    assert r["idle_memory"]["state_bytes_per_episode"] > 0
    # nothing pinned: both processes may use every core this one may
    assert r["server_cpus"] == r["client_cpus"] == list(available_cpus())


def test_batches_used_recovers_model_steps_from_per_call_sizes():
    # 2 steps of 4 episodes, 1 of 2, 3 alone: calls report 4,4,4,4,4,4,4,4,2,2,1,1,1
    assert _batches_used([4] * 8 + [2] * 2 + [1] * 3) == [1, 1, 1, 2, 4, 4]


def test_percentiles_and_config_checks():
    p = percentiles([1.0, 2.0, 3.0, 4.0, 100.0])
    assert p["p50"] == 3.0 and p["p99"] > p["p90"] > p["p50"] and p["mean"] == 22.0
    with pytest.raises(ValueError, match="episodes is 0"):
        BenchConfig(checkpoint="x", episodes=0)
    with pytest.raises(ValueError, match="with a target, pin that server yourself"):
        BenchConfig(checkpoint="x", target="localhost:50051", server_cpus=(0,))


def test_bench_refuses_cores_it_cannot_use_before_starting_anything(checkpoint, capsys):
    from slotvla.cli import main

    missing = str(max(available_cpus()) + 1)
    assert main(["bench", "--checkpoint", str(checkpoint), "--client-cpus", missing]) == 2
    assert f"CPUs [{missing}] are not available here" in capsys.readouterr().err


def test_one_episode_bench_measures_the_gap_pairwise(checkpoint, tmp_path):
    from slotvla.cli import main

    out = tmp_path / "bench1.json"
    core = str(available_cpus()[-1])
    argv = ["bench", "--checkpoint", str(checkpoint), "--episodes", "1", "--steps", "6", "--warmup-steps", "1",
            "--server-cpus", core, "--client-cpus", core, "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    r = json.loads(out.read_text())
    # client and server shared one core (read back from the processes), and this process got its cores back
    assert r["server_cpus"] == r["client_cpus"] == [int(core)] and r["rpc"] == "Act"
    assert os.sched_getaffinity(0) == set(available_cpus())
    pairs = r["interleaved"]
    assert pairs["steps"] == 6
    assert pairs["latency_ms_p50"] > 0 and pairs["inprocess_latency_ms_p50"] > 0
    assert pairs["gap_ms"]["p50"] <= pairs["gap_ms"]["p90"]
    # the pairwise gap and the back-to-back difference of p50s, each under its own key
    assert r["grpc_minus_inprocess_p50_ms_paired"] == pairs["gap_ms"]["p50"]
    assert "grpc_minus_inprocess_p50_ms" not in r
    # the model step alone, the server's against its in-process pair, from the same pairs
    assert r["server_step_ms_p50"] == pairs["server_step_ms_p50"] > 0
    assert r["inprocess_step_ms_p50"] == pairs["inprocess_latency_ms_p50"]
    assert r["grpc_minus_inprocess_p50_ms_back_to_back"] == pytest.approx(
        r["latency_ms"]["p50"] - r["inprocess_latency_ms_p50"], abs=2e-3
    )
    # the bench started the server, so a second phase timed a bare gRPC echo: the transport's floor
    assert pairs["grpc_floor_overhead_ms"]["p50"] > 0
    assert pairs["overhead_ms"]["p50"] > 0
    assert pairs["overhead_over_floor_ms"]["mean"] == pytest.approx(
        pairs["overhead_ms"]["mean"] - pairs["grpc_floor_overhead_ms"]["mean"], abs=2e-3
    )


def test_the_floor_can_be_left_out(checkpoint, tmp_path):
    from slotvla.cli import main

    out = tmp_path / "bench1.json"
    argv = ["bench", "--checkpoint", str(checkpoint), "--episodes", "1", "--steps", "2", "--warmup-steps", "0",
            "--no-grpc-floor", "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    pairs = json.loads(out.read_text())["interleaved"]
    assert pairs["steps"] == 2 and "grpc_floor_overhead_ms" not in pairs


def _answer(round_trip_ms: float, inference_ms: float) -> ActResult:
    return ActResult(0, np.zeros(7, np.float32), {}, 0.25, inference_ms, 1, round_trip_ms, False, None)


def test_the_gap_splits_into_overhead_and_step_and_the_floor_comes_from_its_own_phase():
    # gRPC calls of 14, 15, 16 ms (0.25 queued, steps of 12.5, 13, 13) against in-process steps of 12, 12, 13
    pairs = [Pair(_answer(14.0, 12.5), 12.0), Pair(_answer(15.0, 13.0), 12.0), Pair(_answer(16.0, 13.0), 13.0)]
    floor_pairs = [FloorPair(12.0, 13.0), FloorPair(11.0, 12.5), FloorPair(13.0, 13.5)]  # in-process, echo's trip
    s = interleaved_summary(pairs, floor_pairs)
    assert s["steps"] == 3 and s["gap_ms"]["p50"] == 3.0  # 2, 3, 3
    assert s["latency_ms_p50"] == 15.0 and s["inprocess_latency_ms_p50"] == 12.0
    assert s["floor_phase_inprocess_latency_ms_p50"] == 12.0  # 12, 11, 13
    assert s["overhead_ms"]["p50"] == 1.75  # 14 - 12.75, 15 - 13.25, 16 - 13.25
    assert s["server_step_minus_inprocess_ms"]["p50"] == 0.5  # 0.5, 1, 0
    assert s["server_step_ms_p50"] == 13.0  # 12.5, 13, 13
    assert s["grpc_floor_overhead_ms"]["p50"] == 1.0  # 1, 1.5, 0.5
    # p50 1.75 - 1.0; mean 1.917 - 1.0 (equal to the mean of differences, as means are)
    assert s["overhead_over_floor_ms"] == {"p50": 0.75, "mean": 0.917}
    assert "grpc_floor_overhead_ms" not in interleaved_summary(pairs, None)
