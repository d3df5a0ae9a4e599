"""slotvla serve's torch threads: OpenMP's wait policy, the thread plan and the load of other processes."""

from __future__ import annotations

import os

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs Linux affinity masks")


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


def test_the_thread_plan_is_not_swayed_by_a_stretch_of_half_speed_steps():
    import threading

    import torch
    from slotvla_server.torch_threads import measure_thread_plan

    before = torch.get_num_threads()
    calls = {"b16t2": 0}

    def step(rows: int) -> None:
        threads = torch.get_num_threads()
        ms = {(1, 1): 30.0, (1, 2): 40.0, (16, 1): 100.0, (16, 2): 60.0}[(rows, threads)]
        if (rows, threads) == (16, 2):
            calls["b16t2"] += 1
            if calls["b16t2"] <= 3:  # the host runs the first three of them at half speed
                ms *= 2
        threading.Event().wait(ms / 1e3)

    try:
        plan = measure_thread_plan(step, cores=2, max_batch=16)
        assert (plan.lone, plan.batch) == (1, 2)  # a median over those runs would have said (1, 1)
        assert plan.measured_ms["b16t2"] < 70.0
    finally:
        torch.set_num_threads(before)


def _stat(per_cpu: dict[int, list[int]]) -> str:
    """A /proc/stat with the given per-CPU counters (user nice system idle iowait irq softirq steal)."""
    total = [sum(c) for c in zip(*per_cpu.values(), strict=True)]
    lines = ["cpu  " + " ".join(map(str, total))] + [f"cpu{i} " + " ".join(map(str, c)) for i, c in per_cpu.items()]
    return "\n".join([*lines, "intr 1 2 3", "ctxt 99"]) + "\n"


def test_other_load_counts_work_on_our_cpus_minus_our_own(tmp_path):
    import os

    from slotvla_server.torch_threads import OtherLoad

    tick = 1.0 / os.sysconf("SC_CLK_TCK")
    stat, now, own = tmp_path / "stat", [0.0], [0.0]
    stat.write_text(_stat({0: [0] * 8, 1: [0] * 8, 2: [0] * 8}))
    load = OtherLoad({0, 1}, interval_s=0.5, stat=stat, clock=lambda: now[0], own_cpu_s=lambda: own[0])
    # one second later: CPU 0 ran 1 s of user, nice, system, irq and softirq work in all, CPU 1 0.5 s of
    # user work and idled, waited on I/O and was stolen from the rest; CPU 2 (not ours) was busy throughout
    n = round(1 / tick)
    cpu0 = [n // 5, n // 5, n // 5, 0, 0, n // 5, n // 5, 0]
    cpu1 = [n // 2, 0, 0, n // 4, n // 8, 0, 0, n // 8]
    stat.write_text(_stat({0: cpu0, 1: cpu1, 2: [n, 0, 0, 0, 0, 0, 0, 0]}))
    now[0], own[0] = 1.0, 0.25  # a quarter of a core was this process's own
    assert load.busy_cores() == pytest.approx(1.0 + 0.5 - 0.25, abs=0.02)
    # within the interval the last figure stands; no figure goes below zero
    now[0], own[0] = 1.2, 5.0
    assert load.busy_cores() == pytest.approx(1.25, abs=0.02)
    now[0] = 2.0
    assert load.busy_cores() == 0.0
    assert OtherLoad({0}, stat=tmp_path / "absent").busy_cores() == 0.0


class _Busy:
    def __init__(self, cores: float) -> None:
        self.cores = cores

    def busy_cores(self) -> float:
        return self.cores


def test_a_team_never_outnumbers_the_cores_other_processes_leave_free():
    import torch
    from slotvla_server.torch_threads import ThreadPlan

    before = torch.get_num_threads()
    try:
        others = _Busy(0.0)
        plan = ThreadPlan(lone=1, batch=4, others=others, cores=4)
        plan.apply(8)
        assert torch.get_num_threads() == 4
        others.cores = 1.4  # 2.6 cores free: rounded to 3
        plan.apply(8)
        assert torch.get_num_threads() == 3
        others.cores = 3.9  # nothing free: still one thread
        plan.apply(8)
        assert torch.get_num_threads() == 1
        plan.apply(1)
        assert torch.get_num_threads() == 1
        others.cores = 0.0
        plan.apply(8)
        assert torch.get_num_threads() == 4
    finally:
        torch.set_num_threads(before)


@pytest.mark.skipif(not os.path.isfile("/proc/stat"), reason="needs /proc/stat")
def test_a_busy_neighbour_process_shows_in_other_load_and_our_own_spin_does_not():
    import subprocess
    import sys
    import time

    from slotvla_server.torch_threads import OtherLoad

    load = OtherLoad(interval_s=0.4)

    def spin(seconds: float) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass

    spin(0.6)  # this process's own work
    own_only = load.busy_cores()
    code = "import time\nend = time.time() + 3\nwhile time.time() < end: pass"
    neighbour = subprocess.Popen([sys.executable, "-c", code])
    try:
        time.sleep(0.5)
        load.busy_cores()  # starts an interval with the neighbour spinning
        time.sleep(0.8)
        with_neighbour = load.busy_cores()
    finally:
        neighbour.kill()
        neighbour.wait()
    assert with_neighbour >= own_only + 0.5, (own_only, with_neighbour)
