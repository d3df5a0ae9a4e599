"""slotvla serve's torch thread default: the cores this process may use, capped by a cgroup CPU quota."""

from __future__ import annotations

import os

import pytest
from slotvla_server.torch_threads import usable_cores

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs Linux affinity masks")


def test_without_a_quota_it_is_the_affinity_mask(tmp_path):
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert usable_cores(tmp_path / "cpu.max") == len(os.sched_getaffinity(0))
    assert usable_cores(tmp_path / "absent") == len(os.sched_getaffinity(0))


def test_a_quota_caps_it_rounded_up_and_never_below_one(tmp_path):
    mask = len(os.sched_getaffinity(0))
    (tmp_path / "cpu.max").write_text("150000 100000\n")  # docker --cpus 1.5
    assert usable_cores(tmp_path / "cpu.max") == min(mask, 2)
    (tmp_path / "cpu.max").write_text("1000 100000\n")  # a hundredth of a core
    assert usable_cores(tmp_path / "cpu.max") == 1


def test_openmp_waits_passively_unless_the_environment_already_says(monkeypatch):
    from slotvla_server.torch_threads import prefer_passive_openmp

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
    prefer_passive_openmp()
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    prefer_passive_openmp()
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE"
    monkeypatch.delenv("OMP_WAIT_POLICY")
    monkeypatch.setenv("GOMP_SPINCOUNT", "10000")
    prefer_passive_openmp()
    assert "OMP_WAIT_POLICY" not in os.environ
