"""`slotvla serve`: load a checkpoint and serve it over gRPC until SIGTERM/SIGINT (then drain).

Flags override `SLOTVLA_*` environment variables, which override the defaults (see
slotvla_server.settings). Logs go to stderr; `--ready-file` gets one JSON object once SERVING.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

HELP = "serve a checkpoint over gRPC (stateful episodes, dynamic batching, health, metrics)"

# flag -> settings field; every one defaults to "unset" so the environment and defaults still apply
_FLAGS: list[tuple[str, str, type | None, str]] = [
    ("--checkpoint", "checkpoint", str, "checkpoint directory [SLOTVLA_CHECKPOINT]"),
    ("--device", "device", str, "cpu, cuda or cuda:N [SLOTVLA_DEVICE, cpu]"),
    ("--host", "host", str, "address to bind [SLOTVLA_HOST, 0.0.0.0]"),
    ("--port", "port", int, "gRPC port, 0 for any free one [SLOTVLA_PORT, 50051]"),
    ("--metrics-port", "metrics_port", int, "Prometheus port, 0 any, -1 off [SLOTVLA_METRICS_PORT, 9090]"),
    ("--max-batch", "max_batch", int, "episodes per model step [SLOTVLA_MAX_BATCH, 16]"),
    ("--max-delay-ms", "max_delay_ms", float, "longest batch wait after its first call [SLOTVLA_MAX_DELAY_MS, 5]"),
    ("--max-episodes", "max_episodes", int, "live episodes at most [SLOTVLA_MAX_EPISODES, 4096]"),
    ("--idle-ttl-s", "idle_ttl_s", float, "end episodes idle this long [SLOTVLA_IDLE_TTL_S, 300]"),
    ("--max-message-bytes", "max_message_bytes", int, "largest request [SLOTVLA_MAX_MESSAGE_BYTES, 4 MiB]"),
    ("--token", "token", str, "bearer token required on every call [SLOTVLA_TOKEN, none]"),
    ("--tls-cert", "tls_cert", str, "PEM certificate chain (with --tls-key) [SLOTVLA_TLS_CERT]"),
    ("--tls-key", "tls_key", str, "PEM private key [SLOTVLA_TLS_KEY]"),
    ("--grace-s", "grace_s", float, "on SIGTERM, time left to in-flight calls [SLOTVLA_GRACE_S, 30]"),
    ("--torch-threads", "torch_threads", int, "torch intra-op threads [SLOTVLA_TORCH_THREADS, usable cores]"),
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
    parser.add_argument("--ready-file", default=None, help="write {port, metrics_port, pid} as JSON here once SERVING")


def settings_from(args: argparse.Namespace):
    """ServerSettings from the flags given (others from SLOTVLA_* or defaults)."""
    from slotvla_server.settings import ServerSettings

    given = {dest: getattr(args, dest) for _, dest, _, _ in _FLAGS if hasattr(args, dest)}
    for switch in ("warmup", "inline_lone_steps"):
        if hasattr(args, switch):
            given[switch] = getattr(args, switch)
    return ServerSettings(**given)


async def _serve(settings, ready_file: str | None) -> None:
    import asyncio
    import logging
    import signal

    from slotvla.policy import SlotVLAPolicy
    from slotvla_server.app import PolicyServer
    from slotvla_server.torch_threads import configure_torch

    log = logging.getLogger("slotvla_server")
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
            json.dump({"port": server.port, "metrics_port": server.metrics_port, "pid": os.getpid()}, f)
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
    asyncio.run(_serve(settings, args.ready_file))
    return 0
