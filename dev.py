#!/usr/bin/env python3
"""The README's two commands: `python3 dev.py run` (the main job) and `python3 dev.py test`.

Each one makes its own virtual environment in .venv and installs the project into it first, so both
work on a machine that has nothing but Python. Only the standard library is used here.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
# The CPU wheel of this version lies on this machine's disk; installing it before the project keeps
# pip from resolving `torch` to a multi-GB CUDA build.
TORCH = "torch==2.13.0"
STAMP = VENV / ".slotvla-installed"
INSTALL_LOG = VENV / "install.log"


def sh(*cmd: str | Path, env: dict[str, str] | None = None) -> None:
    """Run a command, echoing it, and stop with its exit code if it fails."""
    print("+", " ".join(str(c) for c in cmd), flush=True)
    result = subprocess.run([str(c) for c in cmd], cwd=ROOT, env=env)
    if result.returncode != 0:
        sys.exit(result.returncode)


def install_step(label: str, *cmd: str | Path) -> None:
    """Run one install command with its output in .venv/install.log; print one line, or the log's end on failure."""
    start = time.perf_counter()
    print(f"+ {label} ...", end=" ", flush=True)
    with INSTALL_LOG.open("a") as log:
        log.write(f"\n$ {' '.join(str(c) for c in cmd)}\n")
        log.flush()
        result = subprocess.run([str(c) for c in cmd], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    if result.returncode != 0:
        print("failed")
        print("".join(INSTALL_LOG.read_text().splitlines(keepends=True)[-40:]), file=sys.stderr)
        print(f"{label} failed (exit {result.returncode}); the whole output is in {INSTALL_LOG}", file=sys.stderr)
        sys.exit(result.returncode)
    print(f"done in {time.perf_counter() - start:.0f} s")


def ensure_venv() -> None:
    """Create .venv and install torch, then the project with every extra (skipped when up to date)."""
    if not PY.exists():
        venv.EnvBuilder(with_pip=True).create(VENV)
    pyproject = ROOT / "pyproject.toml"
    if STAMP.exists() and STAMP.read_text() == pyproject.read_text():
        return
    INSTALL_LOG.write_text("")
    install_step("upgrading pip", PY, "-m", "pip", "install", "--upgrade", "pip")
    install_step(f"installing {TORCH} (CPU wheel)", PY, "-m", "pip", "install", TORCH)
    install_step("installing the project with every extra (.[dev])", PY, "-m", "pip", "install", "-e", ".[dev]")
    STAMP.write_text(pyproject.read_text())


def project_env() -> dict[str, str]:
    """Environment for every project process: offline hub, CPU rendering, a LIBERO config dir."""
    env = dict(os.environ)
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("TRANSFORMERS_OFFLINE", "1")
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env.setdefault("LIBERO_CONFIG_PATH", str(ROOT / ".cache" / "libero"))
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def run_main(args: argparse.Namespace) -> None:
    """The main job on the embedded defaults (see README)."""
    sh(PY, "-m", "slotvla_eval.main_job", *args.rest, env=project_env())


def run_tests(args: argparse.Namespace) -> None:
    """Lint, then the whole test suite (unit, gRPC, sim and slow tests alike)."""
    env = project_env()
    sh(BIN / "ruff", "check", ".", env=env)
    # pytest exits 5 when it collected nothing: that is a failure here, and sh() passes it on.
    sh(PY, "-m", "pytest", *args.rest, env=env)


def parse(argv: list[str]) -> argparse.Namespace:
    """`run` or `test`, and everything after it (flags included) in `rest`, passed through untouched."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, fn in (("run", run_main), ("test", run_tests)):
        sub.add_parser(name, add_help=False).set_defaults(fn=fn)
    # argparse.REMAINDER drops flags such as `--trials 20` that come first; take the command alone.
    args, rest = parser.parse_known_args(argv[:1])
    args.rest = rest + argv[1:]
    return args


def main() -> None:
    args = parse(sys.argv[1:])
    ensure_venv()
    args.fn(args)


if __name__ == "__main__":
    main()
