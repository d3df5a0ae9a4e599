"""slotvla_bench.fuzz against a live `slotvla serve`: a few thousand hostile calls all get a documented
code with a short message naming the field, every call is counted, the log holds no traceback; and
600 requests over the size limit (half without the token) leave the server's RSS where it was."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = [sys.executable, "-m", "slotvla_bench.fuzz"]


def fuzz(*args: str) -> dict:
    out = subprocess.run([*SCRIPT, "--json", *args], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


def test_hostile_calls_get_documented_codes_named_fields_and_are_counted():
    report = fuzz("--requests", "2000", "--oversized", "0", "--threads", "4")
    assert sum(report["codes"].values()) == 2000
    assert "UNKNOWN" not in report["codes"] and "INTERNAL" not in report["codes"]
    assert report["violation_count"] == 0, report["violations"]
    assert report["uncounted_calls"] == {}
    assert report["tracebacks"] == 0 and report["crashes"] == 0
    # the mix reached every documented refusal, and good steps still went through
    assert {
        "OK",
        "INVALID_ARGUMENT",
        "NOT_FOUND",
        "FAILED_PRECONDITION",
        "RESOURCE_EXHAUSTED",
        "UNAUTHENTICATED",
    } <= set(report["codes"])


def test_over_limit_requests_leave_nothing_in_the_servers_memory():
    report = fuzz("--requests", "0", "--oversized", "600")
    assert report["oversized"]["codes"] == {"UNAUTHENTICATED": 300, "RESOURCE_EXHAUSTED": 300}
    rss = report["rss_mb"]
    assert rss["after_idle"] - rss["before_oversized"] < 20, rss
    assert report["crashes"] == 0
