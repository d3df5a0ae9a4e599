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


def _step_taking(ms_by_threads: dict[tuple[int, int], float], seen: list[tuple[int, int]]):
    """A stand-in model step whose time depends on (rows, torch's thread count), as the table says."""
    import threading

    import torch

    def step(rows: int) -> None:
        key = (rows, torch.get_num_threads())
        seen.append(key)
        threading.Event().wait(ms_by_threads[key] / 1e3)

    return step


def test_the_thread_plan_keeps_more_threads_only_where_they_are_clearly_faster():
    import torch
    from slotvla_server.torch_threads import measure_thread_plan

    before = torch.get_num_threads()
    try:
        seen: list[tuple[int, int]] = []
        # batch 1: two threads 5% faster (not enough); batch 16: two threads 40% faster
        table = {(1, 1): 40.0, (1, 2): 38.0, (16, 1): 100.0, (16, 2): 60.0}
        plan = measure_thread_plan(_step_taking(table, seen), cores=2, max_batch=16)
        assert (plan.lone, plan.batch) == (1, 2)
        assert sorted(set(seen)) == sorted(table)  # every size timed with one thread and with both cores
        assert plan.measured_ms["b16t2"] < plan.measured_ms["b16t1"]
        plan.apply(16)
        assert torch.get_num_threads() == 2
        plan.apply(1)
        assert torch.get_num_threads() == 1
        # slower with more threads everywhere (PASSIVE on a small VM): one thread for everything
        slower = {(1, 1): 30.0, (1, 2): 45.0, (16, 1): 100.0, (16, 2): 120.0}
        assert (lambda p: (p.lone, p.batch))(measure_thread_plan(_step_taking(slower, []), 2, 16)) == (1, 1)
        assert measure_thread_plan(_step_taking({}, []), cores=1, max_batch=16).batch == 1  # nothing to time
    finally:
        torch.set_num_threads(before)
