"""How many episodes a worker keeps in flight when `slotvla eval` is not told: four, fewer on a machine
whose free memory would not hold an env (about 1 GB with a camera) for each."""

from __future__ import annotations

import argparse

import pytest
from slotvla_eval.command import add_arguments, build_config
from slotvla_eval.config import DEFAULT_INFLIGHT, default_inflight


def meminfo(tmp_path, available_gb: float):
    path = tmp_path / "meminfo"
    path.write_text(f"MemTotal:       99999999 kB\nMemAvailable:   {int(available_gb * 2**20)} kB\n")
    return path


@pytest.mark.parametrize(
    ("available_gb", "workers", "expected"),
    [
        (20.0, 2, DEFAULT_INFLIGHT),  # 7.5 envs' worth per worker: capped at the default
        (8.0, 2, 3),  # 6 GB to use over 2 workers
        (8.0, 8, 1),  # 0.75 GB per worker still gets one env
        (0.5, 1, 1),
    ],
)
def test_the_default_fits_the_free_memory(tmp_path, available_gb, workers, expected):
    assert default_inflight(workers, meminfo=meminfo(tmp_path, available_gb)) == expected


def test_unreadable_memory_falls_back_to_the_default(tmp_path):
    assert default_inflight(2, meminfo=tmp_path / "missing") == DEFAULT_INFLIGHT
    (tmp_path / "odd").write_text("MemTotal: 1 kB\n")  # no MemAvailable line (old kernels)
    assert default_inflight(2, meminfo=tmp_path / "odd") == DEFAULT_INFLIGHT


def _parsed(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(["--suite", "libero_object", "--target", "127.0.0.1:1", *argv])


def test_eval_takes_the_default_unless_told():
    assert build_config(_parsed("--workers", "5")).worker.inflight == default_inflight(5)
    assert default_inflight(5, requested=7) == 7  # asked for: even beyond what the memory would hold
    assert build_config(_parsed("--inflight", "1")).worker.inflight == 1
    with pytest.raises(ValueError, match="inflight is 0"):
        build_config(_parsed("--inflight", "0"))
