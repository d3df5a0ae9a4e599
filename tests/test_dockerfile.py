"""The Dockerfile's contract, checked statically (CI has no Docker daemon): CPU base by default with a
build argument for a CUDA one, non-root user, `slotvla serve` entry point, a HEALTHCHECK through the
gRPC health service, ports 50051 and 9090, and a build context that holds what the COPY lines name."""

from __future__ import annotations

import fnmatch
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_cpu_base_by_default_and_a_build_argument_for_cuda():
    ins = instructions()
    args = {rest.split("=")[0]: rest.split("=", 1)[1] for word, rest in ins if word == "ARG" and "=" in rest}
    assert args["BASE_IMAGE"].startswith("python:3.11")
    assert ("FROM", "${BASE_IMAGE}") in ins
    assert "cuda" in (ROOT / "Dockerfile").read_text().lower()  # the CUDA build is documented


def test_non_root_user_after_the_installs():
    ins = instructions()
    users = [i for i, (word, _) in enumerate(ins) if word == "USER"]
    assert users and ins[users[-1]][1] not in ("root", "0")
    last_run = max(i for i, (word, _) in enumerate(ins) if word == "RUN")
    assert users[-1] > last_run


def test_entrypoint_ports_and_healthcheck():
    ins = dict(reversed(instructions()))  # first occurrence of each instruction
    assert ins["ENTRYPOINT"] == '["slotvla", "serve"]'
    assert set(ins["EXPOSE"].split()) == {"50051", "9090"}
    assert "slotvla_server.healthcheck" in ins["HEALTHCHECK"]
    env = " ".join(rest for word, rest in instructions() if word == "ENV")
    assert "SLOTVLA_PORT=50051" in env and "SLOTVLA_METRICS_PORT=9090" in env


def test_copied_paths_exist_and_are_not_docker_ignored():
    ignored = [
        p.strip() for p in (ROOT / ".dockerignore").read_text().splitlines() if p.strip() and not p.startswith("#")
    ]
    for word, rest in instructions():
        if word != "COPY":
            continue
        *sources, _dest = rest.split()
        for src in sources:
            assert (ROOT / src).exists(), f"COPY {src}: not in the repository"
            assert not any(fnmatch.fnmatch(src, pat) for pat in ignored), f"COPY {src} but .dockerignore drops it"
    for heavy in (".venv", ".git", "**/node_modules", "data", "results", "checkpoints"):
        assert heavy in ignored, f".dockerignore should keep {heavy} out of the build context"


def test_healthcheck_reads_the_ready_file_the_server_writes():
    # flags after the image name (`--port 46430`) change where the server listens; the health check
    # learns it from the ready file, whose path both read from the same variable
    env = " ".join(rest for word, rest in instructions() if word == "ENV")
    assert re.search(r"SLOTVLA_READY_FILE=/\S+", env)


def test_the_run_example_mounts_a_committed_checkpoint():
    mounts = re.findall(r'\$PWD/(\S+?):/models/checkpoint', (ROOT / "Dockerfile").read_text())
    assert mounts and all((ROOT / m / "config.json").exists() for m in mounts), mounts


def test_the_benchmarks_stay_out_of_the_image():
    ignored = (ROOT / ".dockerignore").read_text().split()
    copied = [src for word, rest in instructions() if word == "COPY" for src in rest.split()[:-1]]
    assert "slotvla_bench" in ignored and not any(src.startswith("slotvla_bench") for src in copied)
    # nothing of them in the server package either
    assert not [p for pat in ("*bench*.py", "grpc_floor.py", "cpu_affinity.py") for p in (ROOT / "server").rglob(pat)]
