"""The README's main job: serve the default checkpoint and evaluate it on LIBERO with local workers.

    python3 dev.py run [--suite libero_object] [--tasks all] [--trials 2] [--workers 2] [--out DIR]

1. the checkpoint: `checkpoints/slotvla-orc-tiny/` (the project's trained default) when present, else
   a fresh `slotvla init` one (said so on the console);
2. `slotvla serve` on free local ports, waited for until its health service says SERVING;
3. `slotvla eval --target` with local worker processes, which writes results under --out;
4. the server is stopped with SIGTERM (graceful drain) whatever happened.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = ROOT / "checkpoints" / "slotvla-orc-tiny"
FRESH_CHECKPOINT = ROOT / ".cache" / "checkpoints" / "slotvla-orc-tiny-untrained"


def slotvla(*args: str) -> list[str]:
    return [sys.executable, "-m", "slotvla.cli", *args]


def resolve_checkpoint(explicit: str | None) -> Path:
    """The checkpoint to serve: the one asked for, the trained default, or a fresh untrained one."""
    if explicit:
        return Path(explicit)
    if (DEFAULT_CHECKPOINT / "model.safetensors").is_file():
        return DEFAULT_CHECKPOINT
    if not (FRESH_CHECKPOINT / "model.safetensors").is_file():
        print(f"no trained default checkpoint at {DEFAULT_CHECKPOINT}; serving an untrained one", file=sys.stderr)
        init = slotvla("init", "--variant", "orc", "--preset", "tiny", "--out", str(FRESH_CHECKPOINT))
        subprocess.run(init, check=True)
    return FRESH_CHECKPOINT


def start_server(checkpoint: Path, ready_file: Path, timeout_s: float = 180.0) -> tuple[subprocess.Popen, dict]:
    """`slotvla serve` on free ports; returns once it has written its ready file (health SERVING)."""
    server = subprocess.Popen(
        # One torch thread: the server shares this machine's cores with the simulator workers, and two
        # processes each spinning several OpenMP threads on the same cores slow each other down.
        slotvla("serve", "--checkpoint", str(checkpoint), "--host", "127.0.0.1", "--port", "0",
                "--metrics-port", "0", "--torch-threads", "1", "--ready-file", str(ready_file))
    )  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"slotvla serve exited with code {server.returncode} before it was ready")
        if ready_file.is_file() and ready_file.stat().st_size:
            return server, json.loads(ready_file.read_text())
        time.sleep(0.2)
    server.terminate()
    raise SystemExit(f"slotvla serve was not ready after {timeout_s:.0f} s")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="serve the default checkpoint and evaluate it on LIBERO")
    p.add_argument("--checkpoint", help="serve this checkpoint instead of the default")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--tasks", default="all")
    p.add_argument("--trials", type=int, default=2, help="trials per task (the paper uses 20)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "results" / "main"))
    p.add_argument("--video", action="store_true")
    args = p.parse_args(argv)

    checkpoint = resolve_checkpoint(args.checkpoint)
    with tempfile.TemporaryDirectory() as tmp:
        server, ready = start_server(checkpoint, Path(tmp) / "ready.json")
        print(f"serving {checkpoint} on 127.0.0.1:{ready['port']} (metrics :{ready['metrics_port']})", flush=True)
        try:
            cmd = slotvla(
                "eval", "--target", f"127.0.0.1:{ready['port']}", "--suite", args.suite, "--tasks", args.tasks,
                "--trials", str(args.trials), "--workers", str(args.workers), "--out", args.out,
            )  # fmt: skip
            if args.video:
                cmd.append("--video")
            code = subprocess.run(cmd).returncode
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=60)
            except subprocess.TimeoutExpired:
                server.kill()
    summary = Path(args.out) / "summary.md"
    if code == 0 and summary.is_file():
        print(summary.read_text())
    return code


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.exit(main())
