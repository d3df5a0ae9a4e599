"""The floor gRPC Python puts under any server here: a bare `grpc.aio` echo with a busy handler.

`slotvla bench --episodes 1` calls it in a phase of its own after the policy server's pairs, with the
same request bytes, and has its handler keep the CPU busy exactly as long as the in-process model step
it pairs with took. What such a call
costs beyond that busy time is the transport alone: the client's and server's gRPC stacks, loopback
TCP, and the wake-ups of sleeping threads. A gRPC Python server
cannot be cheaper than this, so
`overhead - floor` is what the policy call adds on top: SlotVLA Serve's code (decoding, sessions,
batching decisions, the answer, metrics), the client's (`Episode.act`, `ActResult`), and protobuf
encoding and decoding on both sides, which the floor's raw bytes skip.

Wire: one unary method `/slotvla_bench.GrpcFloor/Busy` (a benchmark's own service, not in the product's
`slotvla.v1` namespace or its proto), raw bytes both ways. A request is 8 bytes of
little-endian float64 (milliseconds to stay busy) followed by any payload, which is ignored; the answer
is `reply_bytes` zero bytes, about the size of an `ActResponse`.

    python -m slotvla_bench.grpc_floor --ready-file F   # F gets {"port": ..., "pid": ...}
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import struct
import time

import grpc

SERVICE = "slotvla_bench.GrpcFloor"
METHOD = f"/{SERVICE}/Busy"
_HEADER = struct.Struct("<d")  # busy milliseconds


def request_bytes(busy_ms: float, payload: bytes) -> bytes:
    """What `Busy` takes: the busy time, then the payload (sent only for its size)."""
    if not busy_ms >= 0:
        raise ValueError(f"busy_ms is {busy_ms}, expected >= 0")
    return _HEADER.pack(busy_ms) + payload


def _busy_until(deadline: float) -> None:
    # Spinning, not sleeping: a model step keeps its thread on the CPU, and a sleep would instead add
    # the timer's own wake-up to the floor.
    while time.perf_counter() < deadline:
        pass


async def serve(host: str, port: int, reply_bytes: int, ready_file: str | None) -> None:
    reply = bytes(reply_bytes)

    async def busy(request: bytes, context) -> bytes:
        (busy_ms,) = _HEADER.unpack_from(request)
        _busy_until(time.perf_counter() + busy_ms / 1e3)
        return reply

    handler = grpc.method_handlers_generic_handler(SERVICE, {"Busy": grpc.unary_unary_rpc_method_handler(busy)})
    server = grpc.aio.server(options=[("grpc.max_receive_message_length", 64 * 2**20)])
    server.add_generic_rpc_handlers((handler,))
    bound = server.add_insecure_port(f"{host}:{port}")
    if not bound:
        raise OSError(f"could not bind {host}:{port}")
    await server.start()
    if ready_file:
        tmp = f"{ready_file}.tmp"
        with open(tmp, "w") as f:
            json.dump({"port": bound, "pid": os.getpid()}, f)
        os.replace(tmp, ready_file)
    await server.wait_for_termination()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m slotvla_bench.grpc_floor", description=__doc__.split("\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=0, help="0: any free port")
    parser.add_argument("--reply-bytes", type=int, default=64)
    parser.add_argument("--ready-file", default=None, help="write {port, pid} as JSON here once serving")
    args = parser.parse_args(argv)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(serve(args.host, args.port, args.reply_bytes, args.ready_file))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
