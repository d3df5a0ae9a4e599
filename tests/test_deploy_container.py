"""deploy/container/smoke.sh on this machine: it builds the image (podman, with the base image made by
mmdebstrap when missing), starts it with a committed checkpoint and `--port` given after the image name,
waits for the image's own HEALTHCHECK to pass, steps a 5-step episode from the host through the Python
client, sends SIGTERM and checks a clean exit. The script asserts each step; this test runs it, checks
what it reports and that it left no container or image behind.

Budget (docs/deploy.md), 2-core machine: a first run at most ~20 minutes (measured ~15.5 at load 14: base
image ~8, build ~6; apt ~2 more), 344 s with the base image present; a peak of 2.2 GB under
/var/lib/containers during the build; afterwards only the 245 MB base image stays, the image is removed."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import _debian
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def _engine() -> str:
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "info"], capture_output=True).returncode == 0:
        return "docker"
    _debian.ensure(
        {"podman": "podman", "runc": "runc", "mmdebstrap": "mmdebstrap"},
        companions=("netavark", "aardvark-dns", "containernetworking-plugins", "iptables", "uidmap", "conmon"),
    )
    return "podman"


def test_smoke_script_builds_health_checks_steps_and_stops_the_container(tmp_path):
    engine = _engine()
    image = f"slotvla-serve:test-{os.getpid()}"
    env = {**os.environ, "ENGINE": engine, "IMAGE": image, "PYTHON": sys.executable}
    proc = subprocess.run(["bash", str(ROOT / "deploy" / "container" / "smoke.sh")], env=env, capture_output=True,
                          text=True, timeout=2400)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-6000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["engine"] == engine and report["episode_steps"] == 5 and report["exit_code"] == 0
    assert report["image_bytes"] > 100e6 and report["build_s"] > 0 and report["serving_s"] > 0
    print(json.dumps(report))  # the figures docs/deploy.md quotes (pytest -s shows them)
    leftovers = subprocess.run([engine, "ps", "-a", "--format", "{{.Names}}"], capture_output=True, text=True)
    assert "slotvla-smoke-" not in leftovers.stdout
    assert subprocess.run([engine, "image", "inspect", image], capture_output=True).returncode != 0
