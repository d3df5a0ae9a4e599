"""Token and FLOP accounting, through the `slotvla info` command as users call it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from slotvla.accounting import preset_report


def info(*args: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-m", "slotvla.cli", "info", *args, "--json"], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def tiny() -> dict[str, dict]:
    return {v: info("--variant", v, "--preset", "tiny") for v in ("orc", "oc", "dense")}


def test_visual_tokens_per_variant(tiny):
    orc, oc, dense = tiny["orc"], tiny["oc"], tiny["dense"]
    assert orc["visual_tokens_per_step"] == orc["object_tokens"] + orc["relation_tokens"] == 4 + 24
    assert oc["visual_tokens_per_step"] == oc["object_tokens"] == 4 and oc["relation_tokens"] == 0
    assert dense["visual_tokens_per_step"] == dense["dense_tokens"] == 256


def test_dense_costs_more_than_slots(tiny):
    assert tiny["dense"]["gflops_per_step"] > tiny["orc"]["gflops_per_step"] > tiny["oc"]["gflops_per_step"]
    for report in tiny.values():
        assert report["gflops_per_step"] == pytest.approx(2 * report["gmacs_per_step"], rel=1e-3)


def test_ablation_flags_change_the_token_count():
    assert info("--variant", "oc", "--kept-slots", "8")["visual_tokens_per_step"] == 8
    assert info("--variant", "orc", "--no-filter")["visual_tokens_per_step"] == 24 + 24


def test_checkpoint_info_matches_preset(tmp_path, tiny):
    subprocess.run(
        [sys.executable, "-m", "slotvla.cli", "init", "--variant", "oc", "--out", str(tmp_path / "c")], check=True
    )
    report = info("--checkpoint", str(tmp_path / "c"))
    assert report["params"] == tiny["oc"]["params"]
    assert report["gflops_per_step"] == tiny["oc"]["gflops_per_step"]


def test_paper_preset_counts_on_meta_device():
    # OpenVLA-scale: 7B decoder over 256 dense tokens + prompt, DINOv2 + SigLIP towers at 224 px.
    dense = preset_report("dense", "paper")
    assert dense["device"] == "meta"
    assert dense["params"] > 7e9
    assert abs(dense["gmacs_per_step"] - 2112) / 2112 < 0.15  # the paper's Table "Benchmark on LIBERO+"
    orc = preset_report("orc", "paper")
    assert orc["gmacs_per_step"] < dense["gmacs_per_step"] / 3


def test_info_imports_neither_grpc_nor_mujoco():
    code = (
        "import sys; from slotvla.cli import main; main(['info', '--variant', 'oc', '--json']); "
        "bad = [m for m in ('grpc', 'mujoco', 'robosuite', 'libero') if m in sys.modules]; "
        "sys.exit(f'imported {bad}' if bad else 0)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
