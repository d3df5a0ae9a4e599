"""slotvla_bench.render_cost renders a real LIBERO scene and reports where a frame's cost goes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = [sys.executable, "-m", "slotvla_bench.render_cost"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*SCRIPT, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.mark.sim
def test_a_frame_is_split_into_meshes_and_the_rest():
    out = run("--suite", "libero_goal", "--task", "4", "--size", "64", "--frames", "2", "--resets", "1")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.splitlines()[-1])
    assert report["task"] == "put_the_bowl_on_the_plate" and report["image_size"] == 64
    assert 0 < report["mesh_geoms_drawn"] <= report["geoms_drawn"] and report["mesh_faces_drawn"] > 1000
    for key in ("rgb_depth_cpu_ms", "segmentation_cpu_ms", "rgb_depth_without_meshes_cpu_ms",
                "rgb_depth_without_reflection_cpu_ms", "hard_reset_cpu_s", "soft_reset_cpu_s"):
        assert report[key] > 0
    # the flat stove's box top reflects the scene in libero_goal's kitchen, visibly
    assert "flat_stove_1_base_vis" in report["reflective_geoms_drawn"]
    assert 0 < report["pixels_changed_without_reflection"] < 1


def test_bad_counts_are_refused_naming_every_flag():
    out = run("--frames", "0")
    assert out.returncode == 2 and "--frames 0, --size 128 and --resets 3 must all be >= 1" in out.stderr
