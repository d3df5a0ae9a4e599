"""The cores this process may use (`slotvla serve`'s torch threads, `slotvla train`'s processes): the
affinity mask capped by a cgroup CPU quota."""

from __future__ import annotations

import os

import pytest

from slotvla.cores import usable_cores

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
