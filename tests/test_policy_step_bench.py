"""slotvla_bench.policy_step runs real steps of a fresh tiny model and prints the keys it documents."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = [sys.executable, "-m", "slotvla_bench.policy_step"]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*SCRIPT, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_pauses_are_timed_one_entry_each():
    out = run("--steps", "2", "--pauses-ms", "0,1.5", "--rounds", "1", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["variant"] == "orc" and report["batch1_latency_ms_p50"] > 0
    after = report["batch1_latency_ms_p50_after_pause_ms"]
    assert set(after) == {"0", "1.5"} and all(v > 0 for v in after.values())


def test_bad_pauses_are_refused_with_what_was_expected():
    for bad in ("0,-2", "inf"):
        out = run("--pauses-ms", bad)
        assert out.returncode == 2 and "expected finite pauses >= 0" in out.stderr
    out = run("--rounds", "0")
    assert out.returncode == 2 and "--rounds is 0, expected >= 1" in out.stderr
    out = run("--pauses-ms", "soon")
    assert out.returncode == 2 and "expected comma-separated milliseconds" in out.stderr
