"""The baseline that `slotvla_bench/websocket_compare.py` measures SlotVLA Serve against: a plain websocket
policy server of the kind robot-learning code runs today (asyncio, msgpack, one blocking step per
message, one torch thread), with the same `SlotVLAPolicy` inside. A benchmark stand-in, not a product.

    python -m slotvla_bench.websocket_server --checkpoint DIR [--port 0] [--ready-file F]

One connection is one episode. The first message is {"instruction": str, "seed": int}; every later one
is {"image": raw (n_cameras, H, W, 3) uint8 bytes, "proprio": raw float32 bytes}, answered
with {"action": raw float32 bytes, "step_ms": the model step's milliseconds}, as `slotvla serve`'s
answer carries its `inference_ms`, so that a comparison can tell the step from the transport. Steps
run inline in the connection's handler, so the event loop serves one message at a time, as such
servers do.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import time

import msgpack
import numpy as np
import torch
import websockets

from slotvla.policy import SlotVLAPolicy


async def serve(policy: SlotVLAPolicy, port: int, ready_file: str | None) -> None:
    """Serve `policy` on 127.0.0.1:`port` until cancelled; write {port, pid} to `ready_file` once bound."""
    size, cams = policy.cfg.image_size, len(policy.cfg.cameras)

    async def episode(ws) -> None:
        hello = msgpack.unpackb(await ws.recv())
        state = policy.new_episode(hello["instruction"], int(hello["seed"]))
        async for message in ws:
            obs = msgpack.unpackb(message)
            images = np.frombuffer(obs["image"], np.uint8).reshape(1, cams, size, size, 3)
            proprio = np.frombuffer(obs["proprio"], np.float32)[None]  # (1, proprio_dim)
            t0 = time.perf_counter()
            result = policy.step([state], images, proprio)  # blocking: the loop waits, as in such servers
            step_ms = (time.perf_counter() - t0) * 1e3
            state = result.states[0]
            await ws.send(msgpack.packb({"action": result.actions[0].tobytes(), "step_ms": step_ms}))

    async with websockets.serve(episode, "127.0.0.1", port, compression=None, max_size=2**24) as server:
        bound = server.sockets[0].getsockname()[1]
        if ready_file:
            with open(f"{ready_file}.tmp", "w") as f:
                json.dump({"port": bound, "pid": os.getpid()}, f)
            os.replace(f"{ready_file}.tmp", ready_file)
        await asyncio.Future()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads (default 1, as such servers run)")
    p.add_argument("--ready-file", default=None)
    args = p.parse_args()
    torch.set_num_threads(args.torch_threads)
    policy = SlotVLAPolicy.from_checkpoint(args.checkpoint)
    asyncio.run(serve(policy, args.port, args.ready_file))


if __name__ == "__main__":
    main()
