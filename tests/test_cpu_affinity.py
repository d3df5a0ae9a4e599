"""CPU pinning for `slotvla bench --server-cpus/--client-cpus`: parsing, this process's threads, a child's."""

from __future__ import annotations

import os
import threading

import pytest
from slotvla_server.benchmark import ChildServer
from slotvla_server.cpu_affinity import available_cpus, check_available, parse_cpus, pinned

ALL = available_cpus()
needs_two = pytest.mark.skipif(len(ALL) < 2, reason="pinning to a subset needs at least 2 usable CPUs")


def test_cpu_lists_parse_as_taskset_writes_them():
    assert parse_cpus("0") == (0,)
    assert parse_cpus("3,0-2") == (0, 1, 2, 3)
    assert parse_cpus(" 1 , 1-1 ") == (1,)


@pytest.mark.parametrize("text", ["", "a", "0;1", "2-1", "-1", "0-"])
def test_a_cpu_list_that_is_not_one_is_refused_with_the_expected_form(text):
    with pytest.raises(ValueError, match=r"expected CPU numbers such as '0', '0,2' or '0-3'"):
        parse_cpus(text)


def test_a_cpu_this_process_may_not_use_is_named():
    missing = max(ALL) + 1
    with pytest.raises(ValueError, match=rf"CPUs \[{missing}\] are not available here"):
        check_available((0, missing))


def _mask_of(thread: threading.Thread) -> set[int]:
    return os.sched_getaffinity(thread.native_id)


@needs_two
def test_pinned_moves_every_thread_and_gives_each_its_mask_back():
    one = (ALL[-1],)
    stop = threading.Event()
    older = threading.Thread(target=stop.wait)
    older.start()
    try:
        with pinned(one):
            newer = threading.Thread(target=stop.wait)  # started inside: inherits the pinned mask
            newer.start()
            assert os.sched_getaffinity(0) == set(one)
            assert _mask_of(older) == set(one) and _mask_of(newer) == set(one)
        assert os.sched_getaffinity(0) == set(ALL)
        assert _mask_of(older) == set(ALL) and _mask_of(newer) == set(ALL)
    finally:
        stop.set()
        older.join()


def test_pinned_without_a_list_changes_nothing():
    with pinned(None):
        assert os.sched_getaffinity(0) == set(ALL)


@needs_two
def test_a_child_server_runs_all_its_threads_on_the_cores_it_was_given():
    server = ChildServer("slotvla_server.grpc_floor", [], cpus=(ALL[0],)).wait_ready(60)
    try:
        tasks = os.listdir(f"/proc/{server.pid}/task")
        assert len(tasks) > 1  # gRPC's own threads too
        assert all(os.sched_getaffinity(int(tid)) == {ALL[0]} for tid in tasks)
    finally:
        server.stop()
    assert os.sched_getaffinity(0) == set(ALL)
