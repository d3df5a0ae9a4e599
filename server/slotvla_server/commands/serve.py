"""`slotvla serve`: load a checkpoint and serve it over gRPC until SIGTERM/SIGINT (then drain).

Flags override `SLOTVLA_*` environment variables, which override the defaults (see
slotvla_server.settings). Logs go to stderr; `--ready-file` (or `SLOTVLA_READY_FILE`) gets one JSON
object once SERVING: the address actually bound and whether it is TLS, which is what
`python -m slotvla_server.healthcheck` reads, so a container's health check follows the port and TLS
however they were given (flags after the image name or the environment).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

HELP = "serve a checkpoint over gRPC (stateful episodes, dynamic batching, health, metrics)"

# flag -> settings field; every one defaults to "unset" so the environment and defaults still apply
_FLAGS: list[tuple[str, str, type | None, str]] = [
    ("--checkpoint", "checkpoint", str, "checkpoint directory [SLOTVLA_CHECKPOINT]"),
    ("--device", "device", str, "cpu, cuda or cuda:N [SLOTVLA_DEVICE, cpu]"),
    ("--host", "host", str, "address to bind [SLOTVLA_HOST, 0.0.0.0]"),
    ("--port", "port", int, "gRPC port, 0 for any free one [SLOTVLA_PORT, 50051]"),
    ("--metrics-port", "metrics_port", int, "Prometheus port, 0 any, -1 off [SLOTVLA_METRICS_PORT, 9090]"),
    ("--metrics-host", "metrics_host", str, "address to bind the metrics port [SLOTVLA_METRICS_HOST, --host]"),
    ("--max-batch", "max_batch", int, "episodes per model step [SLOTVLA_MAX_BATCH, 16]"),
    ("--max-delay-ms", "max_delay_ms", float, "batch closes this long after its last call [SLOTVLA_MAX_DELAY_MS, 5]"),
    ("--max-episodes", "max_episodes", int, "live episodes at most [SLOTVLA_MAX_EPISODES, 4096]"),
    ("--idle-ttl-s", "idle_ttl_s", float, "end episodes idle this long [SLOTVLA_IDLE_TTL_S, 300]"),
    ("--max-message-bytes", "max_message_bytes", int, "largest request [SLOTVLA_MAX_MESSAGE_BYTES, 4 MiB]"),
    ("--token", "token", str, "bearer token required on every call [SLOTVLA_TOKEN, none]"),
    ("--tokens", "tokens_file", str, 'JSON {"client": "token"}: named clients [SLOTVLA_TOKENS_FILE, none]'),
    ("--tls-cert", "tls_cert", str, "PEM certificate chain (with --tls-key) [SLOTVLA_TLS_CERT]"),
    ("--tls-key", "tls_key", str, "PEM private key [SLOTVLA_TLS_KEY]"),
    ("--grace-s", "grace_s", float, "on SIGTERM, time left to in-flight calls [SLOTVLA_GRACE_S, 30]"),
    ("--torch-threads", "torch_threads", int, "torch intra-op threads [SLOTVLA_TORCH_THREADS, usable cores]"),
    ("--malloc-arenas", "malloc_arenas", int, "glibc malloc arenas, 0 glibc's default [SLOTVLA_MALLOC_ARENAS, 2]"),
    ("--log-level", "log_level", str, "DEBUG, INFO, WARNING [SLOTVLA_LOG_LEVEL, INFO]"),
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, dest, kind, help_text in _FLAGS:
        parser.add_argument(flag, dest=dest, type=kind, default=argparse.SUPPRESS, help=help_text)
    parser.add_argument(
        "--no-warmup", dest="warmup", action="store_false", default=argparse.SUPPRESS, help="skip the warm-up steps"
    )
    parser.add_argument(
        "--no-inline-lone-steps",
        dest="inline_lone_steps",
        action="store_false",
        default=argparse.SUPPRESS,
        help="run a lone episode's steps on the model thread too [SLOTVLA_INLINE_LONE_STEPS=false]",
    )
    parser.add_argument(
        "--ready-file",
        default=os.environ.get("SLOTVLA_READY_FILE") or None,
        help="write {port, host, tls_cert, metrics_port, pid} as JSON here once SERVING [SLOTVLA_READY_FILE]",
    )


def settings_from(args: argparse.Namespace):
    """ServerSettings from the flags given (others from SLOTVLA_* or defaults)."""
    from slotvla_server.settings import ServerSettings

    given = {dest: getattr(args, dest) for _, dest, _, _ in _FLAGS if hasattr(args, dest)}
    for switch in ("warmup", "inline_lone_steps"):
        if hasattr(args, switch):
            given[switch] = getattr(args, switch)
    return ServerSettings(**given)


def limit_malloc_arenas(arenas: int) -> bool:
    """Cap glibc's malloc arenas (M_ARENA_MAX); False where there is no glibc or `arenas` is 0.

    gRPC reads each request on one of its threads into one buffer; with glibc's default of up to 8
    arenas per core, each thread's arena keeps the freed buffers of large requests (refused ones
    included) for reuse, so RSS grows by about 18 MB over the first few hundred 1.3 MB requests and
    never returns it. Two arenas keep that under 5 MB (slotvla_bench/fuzz.py, rss_mb)."""
    if arenas <= 0:
        return False
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        mallopt = getattr(libc, "mallopt", None)
    except OSError:
        return False
    m_arena_max = -8  # from glibc's malloc.h
    return bool(mallopt is not None and mallopt(m_arena_max, int(arenas)) == 1)


def ready_record(settings, port: int, metrics_port: int | None) -> dict:
    """What the ready file says: where the server listens and how to reach it (healthcheck reads it)."""
    cert = settings.tls_cert
    return {
        "port": port,
        "host": settings.host,
        "tls_cert": str(Path(cert).resolve()) if cert is not None else None,
        "metrics_port": metrics_port,
        "pid": os.getpid(),
    }


async def _serve(settings, ready_file: str | None) -> None:
    import asyncio
    import logging
    import signal

    from slotvla.policy import SlotVLAPolicy
    from slotvla_server.app import PolicyServer
    from slotvla_server.torch_threads import configure_torch

    log = logging.getLogger("slotvla_server")
    limit_malloc_arenas(settings.malloc_arenas)
    if ready_file and os.path.exists(ready_file):
        os.remove(ready_file)  # left by an earlier run (a restarted container): not this server's address
    # Here, on the event loop's thread: on a CPU every model call runs on it (slotvla_server.batcher),
    # so the policy loads on it too, and torch's one OpenMP team is the one this thread starts.
    threads = configure_torch(settings.torch_threads)
    log.info("torch intra-op threads: %d", threads)
    policy = SlotVLAPolicy.from_checkpoint(settings.checkpoint, device=settings.device)
    server = PolicyServer(policy, settings)
    await server.start()
    loop = asyncio.get_running_loop()
    drains: list[asyncio.Task] = []

    def on_signal(signum: int) -> None:
        if not drains:
            log.info("got %s: draining (grace %g s)", signal.Signals(signum).name, settings.grace_s)
            drains.append(loop.create_task(server.drain()))

    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, on_signal, signum)
    if ready_file:
        tmp = f"{ready_file}.tmp"
        with open(tmp, "w") as f:
            json.dump(ready_record(settings, server.port, server.metrics_port), f)
        os.replace(tmp, ready_file)  # atomic: a reader never sees half a file
    await server.wait_stopped()


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    try:
        settings = settings_from(args)
    except Exception as exc:  # pydantic's ValidationError names each bad field
        print(f"slotvla serve: invalid settings: {exc}", file=sys.stderr)
        return 2
    if settings.checkpoint is None:
        print("slotvla serve: --checkpoint (or SLOTVLA_CHECKPOINT) is required", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=settings.log_level.upper(), stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    from slotvla_server.torch_threads import prefer_passive_openmp

    prefer_passive_openmp()  # before torch loads (slotvla_server.torch_threads)
    from slotvla.checkpoint import CheckpointError

    try:
        asyncio.run(_serve(settings, args.ready_file))
    except CheckpointError as exc:  # says which file or base folder is wrong and what was expected
        print(f"slotvla serve: {exc}", file=sys.stderr)
        return 2
    return 0
