"""CPU pinning for `slotvla bench --server-cpus/--client-cpus`: parsing, this process's threads, a child's."""

from __future__ import annotations

import os
import sys
import threading

import pytest
from slotvla_server.spawn import spawned

from slotvla_bench.cpu_affinity import available_cpus, check_available, parse_cpus, pinned

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="CPU pinning is Linux only")
ALL = available_cpus() if sys.platform.startswith("linux") else (0,)
needs_two = pytest.mark.skipif(len(ALL) < 2, reason="pinning to a subset needs at least 2 usable CPUs")


def test_cpu_lists_parse_as_taskset_writes_them():
    assert parse_cpus("0") == (0,)
    assert parse_cpus("3,0-2") == (0, 1, 2, 3)
    assert parse_cpus(" 1 , 1-1 ") == (1,)


@pytest.mark.parametrize("text", ["", "a", "0;1", "2-1", "-1", "0-", "1-2-3", "1_0", "+1", "\u0661", "0-100000000"])
def test_a_cpu_list_that_is_not_one_is_refused_with_the_expected_form(text):
    with pytest.raises(ValueError, match=r"expected CPU numbers such as '0', '0,2' or '0-3'"):
        parse_cpus(text)


def test_a_cpu_this_process_may_not_use_is_named():
    missing = max(ALL) + 1
    with pytest.raises(ValueError, match=rf"CPUs \[{missing}\] are not available here"):
        check_available((ALL[0], missing))
    with pytest.raises(ValueError, match="the CPU list is empty"):
        check_available(())


def _mask_of(thread: threading.Thread) -> set[int]:
    return os.sched_getaffinity(thread.native_id)


@needs_two
def test_pinned_moves_every_thread_and_gives_each_its_mask_back():
    one, other = (ALL[-1],), {ALL[0]}
    stop = threading.Event()
    older = threading.Thread(target=stop.wait)
    older.start()
    os.sched_setaffinity(older.native_id, other)  # a mask of its own, unlike the calling thread's
    try:
        with pinned(one):
            newer = threading.Thread(target=stop.wait)  # started inside: inherits the pinned mask
            newer.start()
            assert os.sched_getaffinity(0) == set(one)
            assert _mask_of(older) == set(one) and _mask_of(newer) == set(one)
        assert os.sched_getaffinity(0) == set(ALL)
        assert _mask_of(older) == other  # its own old mask, not the caller's
        assert _mask_of(newer) == set(ALL)  # started meanwhile: the calling thread's old mask
    finally:
        stop.set()
        older.join()


@needs_two
def test_pinned_gives_the_masks_back_when_the_body_raises():
    with pytest.raises(RuntimeError, match="inside"), pinned((ALL[-1],)):
        assert os.sched_getaffinity(0) == {ALL[-1]}
        raise RuntimeError("inside")
    assert os.sched_getaffinity(0) == set(ALL)


def test_pinned_without_a_list_changes_nothing():
    with pinned(None):
        assert os.sched_getaffinity(0) == set(ALL)


@needs_two
def test_a_child_server_runs_all_its_threads_on_the_cores_it_was_given():
    with spawned("slotvla_bench.grpc_floor", cpus=(ALL[0],), timeout_s=60) as server:
        tasks = os.listdir(f"/proc/{server.pid}/task")
        assert len(tasks) > 1  # gRPC's own threads too
        assert all(os.sched_getaffinity(int(tid)) == {ALL[0]} for tid in tasks)
    assert os.sched_getaffinity(0) == set(ALL)
