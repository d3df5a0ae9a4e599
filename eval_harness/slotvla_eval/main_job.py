"""The main job: serve a checkpoint and evaluate it on LIBERO with local workers (`python3 dev.py run`).

    python -m slotvla_eval.main_job [--checkpoint DIR] [--suite libero_object] [--tasks all] [--trials 2]
                                    [--workers 2] [--out results/main] [--video]

1. the checkpoint: `--checkpoint DIR`, else `checkpoints/slotvla-orc-tiny` under the current directory
   (the project's trained default, found so when run from the repository root as `dev.py run` does);
2. `slotvla serve` on free local ports (`slotvla_server.spawn.spawned_server`), waited for until its
   health service says SERVING; its log goes to OUT/server.log;
3. `slotvla eval --target` with local worker processes, which writes results under --out, its tables
   labelled with the checkpoint's folder name and digest;
4. the server's CPU seconds are added to OUT/server_cpu.json (summary.json counts the evaluator's), and
   it is stopped with SIGTERM (graceful drain) whatever happened.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from slotvla_eval.termination import Terminated, sigterm_raises

DEFAULT_CHECKPOINT = Path("checkpoints") / "slotvla-orc-tiny"
WEIGHTS_FILE = "model.safetensors"  # slotvla.checkpoint.WEIGHTS_FILE (not imported: it brings torch)


class CheckpointNotFound(ValueError):
    """No checkpoint where one was asked for (or expected by default)."""


def slotvla(*args: str) -> list[str]:
    return [sys.executable, "-m", "slotvla.cli", *args]


def resolve_checkpoint(explicit: str | None, cwd: Path | None = None) -> Path:
    """The checkpoint folder to serve: `explicit`, else the default under `cwd` (the current directory)."""
    path = Path(explicit) if explicit else (cwd or Path.cwd()) / DEFAULT_CHECKPOINT
    if (path / WEIGHTS_FILE).is_file():
        return path
    if explicit:
        raise CheckpointNotFound(
            f"--checkpoint {path}: no {WEIGHTS_FILE} there; expected a folder written by `slotvla init` or "
            "`slotvla train`"
        )
    raise CheckpointNotFound(
        f"no checkpoint at {path} (the default, {DEFAULT_CHECKPOINT}, under the current directory): run from "
        "the repository root, or give --checkpoint DIR (`slotvla init --variant orc --preset tiny --out DIR` "
        "makes an untrained one)"
    )


def checkpoint_label(checkpoint: Path, digest: str) -> str:
    """How the results name the checkpoint: its folder and the start of its content digest."""
    algo, _, hexdigest = digest.partition(":")
    short = f"{algo}:{hexdigest[:12]}" if hexdigest else digest[:12]
    return f"{checkpoint.resolve().name} ({short})"


SERVER_CPU_FILE = "server_cpu.json"


def record_server_cpu(path: Path, pid: int) -> None:
    """Add the CPU seconds of the server `pid` served this run with to `path` ({"cpu_s", "invocations"}),
    read while it still runs. summary.json's `overall.cpu_s` counts the evaluator and its workers, not
    the policy server, which is part of what the evaluation costs; a resumed evaluation adds its run."""
    from slotvla.cpu_time import pid_cpu_s
    from slotvla.run_record import write_whole

    cpu_s = pid_cpu_s(pid)
    if cpu_s is None:
        return
    record = json.loads(path.read_text()) if path.is_file() else {"cpu_s": 0.0, "invocations": 0}
    record = {"cpu_s": round(record["cpu_s"] + cpu_s, 1), "invocations": record["invocations"] + 1}
    write_whole(path, json.dumps(record) + "\n")


def run_evaluator(cmd: list[str]) -> int:
    """Run `slotvla eval` to its end and return its exit status. Stopped by SIGTERM, it passes the
    signal on (where a process-group signal, `timeout`'s, has not already reached the evaluator) and
    waits while the evaluator writes its run's record, then returns the evaluator's status (143), so
    that the main job still reads its server's CPU seconds: both halves of the chunk's cost are kept."""
    proc = subprocess.Popen(cmd)
    with sigterm_raises():
        try:
            code = proc.wait()
        except Terminated:
            proc.terminate()  # the evaluator's own handler takes the first SIGTERM and ignores a second
            code = proc.wait()
    # killed by a signal before its handler was in place (still importing): the shell's 128 + N
    return 128 - code if code < 0 else code


def main(argv: list[str] | None = None) -> int:
    try:
        with sigterm_raises():  # stopped while the server starts: it is still stopped on the way out
            return _main(argv)
    except Terminated as stop:
        print("main job: stopped by SIGTERM; the same command resumes the evaluation", file=sys.stderr)
        return stop.code


def _main(argv: list[str] | None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help=f"serve this checkpoint folder (default: ./{DEFAULT_CHECKPOINT})")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--tasks", default="all")
    p.add_argument("--trials", type=int, default=2, help="trials per task (the paper uses 20)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(Path("results") / "main"))
    p.add_argument("--video", action="store_true")
    args = p.parse_args(argv)
    try:
        checkpoint = resolve_checkpoint(args.checkpoint)
    except CheckpointNotFound as exc:
        print(f"main job: {exc}", file=sys.stderr)
        return 2

    from slotvla_client import PolicyClient
    from slotvla_server.spawn import ServerStartError, spawned_server

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        # One torch thread: the server shares this machine's cores with the simulator workers, and two
        # processes each spinning several OpenMP threads on the same cores slow each other down.
        with spawned_server(checkpoint, "--torch-threads", "1", log_path=out / "server.log") as server:
            with PolicyClient(server.target, timeout_s=30.0) as client:
                label = checkpoint_label(checkpoint, client.model_info().checkpoint_digest)
            print(f"serving {label} from {checkpoint} on {server.target} (metrics :{server.metrics_port}, "
                  f"log {server.log_path})", flush=True)  # fmt: skip
            cmd = slotvla(
                "eval", "--target", server.target, "--label", label, "--suite", args.suite, "--tasks", args.tasks,
                "--trials", str(args.trials), "--workers", str(args.workers), "--out", args.out,
            )  # fmt: skip
            if args.video:
                cmd.append("--video")
            code = run_evaluator(cmd)
            record_server_cpu(out / SERVER_CPU_FILE, server.pid)  # a server that drained and exited still counts
    except ServerStartError as exc:
        print(f"main job: {exc}", file=sys.stderr)
        return 1
    summary = out / "summary.md"
    if code == 0 and summary.is_file():
        print(summary.read_text())
    return code


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.exit(main())
