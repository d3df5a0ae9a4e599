"""Debian packages a deploy test needs, installed with apt-get when missing (CI runs as root on Debian)."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest


def ensure(binaries: dict[str, str], companions: tuple[str, ...] = ()) -> None:
    """Make every binary of {binary: debian package} available, installing the missing packages (and
    `companions`, packages they work with but do not depend on) with apt-get; fail where apt cannot."""
    missing = sorted({pkg for binary, pkg in binaries.items() if shutil.which(binary) is None})
    if not missing:
        return
    if shutil.which("apt-get") is None or os.geteuid() != 0:
        pytest.fail(f"needs {' '.join(missing)} (Debian packages; apt-get as root installs them)")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run(["apt-get", "update", "-q"], check=True, env=env, capture_output=True, timeout=600)
    subprocess.run(["apt-get", "install", "-y", "-q", "--no-install-recommends", *missing, *companions],
                   check=True, env=env, capture_output=True, timeout=1200)  # fmt: skip
    still = [binary for binary in binaries if shutil.which(binary) is None]
    assert not still, f"apt-get installed {missing} but {still} are still not on PATH"
