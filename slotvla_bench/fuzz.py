"""Hostile-input fuzz of a live `slotvla serve` (fresh tiny checkpoint) over loopback; prints JSON.

    python -m slotvla_bench.fuzz [--requests 20000] [--oversized 2000] [--seed 0] [--threads 8] [--json]

Starts the server as a child process with a token, then sends `--requests` calls drawn from a mix of
hostile kinds (random and truncated bytes with and without the token, invalid UTF-8, values of 20,000
characters, proprio of 3.4e38, NaN, bad image bytes, steps out of order, over-limit messages) and some
good steps, each to Act, StreamEpisode, StartEpisode or EndEpisode. For each call it checks the status
code is one the proto documents for that input, and that the message names the field and is under
1 KB. Then `--oversized` requests over --max-message-bytes (half without the token) measure what they
leave in the server's RSS. Finally it reads the server's metrics (every call counted?) and its log
(tracebacks?), and checks the server still answers a good step.

Keys: requests, codes {code: count}, violations (the first 20 calls that broke a rule), violation_count,
uncounted_calls, tracebacks, crashes, rss_mb {start, before_oversized, after_oversized, after_idle},
oversized, wall_s.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import sys
import tempfile
import threading
import time
import urllib.request
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
import numpy as np
import psutil
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client._proto import policy_pb2_grpc as pb_grpc
from slotvla_client.images import encode_image
from slotvla_server.spawn import spawned_server

TOKEN = "fuzz-token-0123456789"
AUTH = (("authorization", f"Bearer {TOKEN}"),)
MAX_MESSAGE_BYTES = 1024 * 1024
SERVICE = "/slotvla.v1.PolicyService/"
MAX_DETAILS = 1024


def start_server(checkpoint: Path, log_path: Path):
    """`slotvla serve` in a child process with a token, metrics on loopback, until SERVING (a context
    manager yielding `slotvla_server.spawn.Spawned`); its log goes to `log_path`."""
    env = dict(os.environ, SLOTVLA_METRICS_HOST="127.0.0.1")
    flags = ("--token", TOKEN, "--max-message-bytes", str(MAX_MESSAGE_BYTES), "--idle-ttl-s", "600")
    return spawned_server(checkpoint, *flags, "--max-delay-ms", "0", env=env, log_path=log_path, timeout_s=300)


class Fuzzer:
    """Draws hostile calls; each returns (kind, code name, details, allowed codes, word the message needs)."""

    def __init__(self, channel: grpc.Channel, info: pb.ModelInfo, seed: int):
        self.channel = channel
        self.stub = pb_grpc.PolicyServiceStub(channel)
        self.info = info
        self.seed = seed
        self.raw = {
            name: channel.unary_unary(SERVICE + name, request_serializer=None, response_deserializer=None)
            for name in ("Act", "StartEpisode", "EndEpisode")
        }
        self.raw_stream = channel.stream_stream(
            SERVICE + "StreamEpisode", request_serializer=None, response_deserializer=None
        )
        s = info.image_size
        self.images = [encode_image(c, np.zeros((s, s, 3), np.uint8)) for c in info.cameras]
        self.lock = threading.Lock()
        self.episodes: list[list] = []  # [episode_id, next step]; each fuzz thread keeps its own
        self.calls = Counter()  # calls sent per method

    # -- helpers

    def observation(self, proprio=None) -> pb.Observation:
        return pb.Observation(images=self.images, proprio=[0.0] * self.info.proprio_dim if proprio is None else proprio)

    def start(self) -> str:
        self.calls["StartEpisode"] += 1
        r = self.stub.StartEpisode(
            pb.StartEpisodeRequest(instruction="open the drawer", seed=0), metadata=AUTH, timeout=30
        )
        return r.episode_id

    def good_request(self, ep: list) -> pb.ActRequest:
        return pb.ActRequest(episode_id=ep[0], step=ep[1], observation=self.observation())

    def call(self, method: str, body, metadata=AUTH, stream: bool = False) -> tuple[str, str]:
        """-> (code name, details); body is bytes (sent as is) or a message."""
        self.calls["StreamEpisode" if stream else method] += 1
        data = body if isinstance(body, bytes) else body.SerializeToString()
        try:
            if stream:
                list(self.raw_stream(iter([data]), metadata=metadata, timeout=30))
            else:
                self.raw[method](data, metadata=metadata, timeout=30)
            return "OK", ""
        except grpc.RpcError as e:
            return e.code().name, e.details() or ""

    # -- the kinds of call

    def one(self, rng: random.Random, ep: list) -> tuple[str, str, str, set[str], str]:
        kind = rng.choice(KINDS)
        return (kind, *getattr(self, f"k_{kind}")(rng, ep))

    def k_random_bytes(self, rng, ep):
        body = rng.randbytes(rng.randint(1, 300))
        code, details = self.call("Act", body, stream=rng.random() < 0.3)
        return code, details, {"INVALID_ARGUMENT", "NOT_FOUND"}, ""

    def k_truncated(self, rng, ep):
        data = self.good_request(ep).SerializeToString()
        body = data[: rng.randint(1, len(data) - 1)]
        stream = rng.random() < 0.3
        code, details = self.call("Act", body, stream=stream)
        if stream:  # a failed streamed step ends its episode: go on with a new one
            ep[:] = [self.start(), 0]
        return code, details, {"INVALID_ARGUMENT", "NOT_FOUND", "FAILED_PRECONDITION"}, ""

    def k_no_token(self, rng, ep):
        body = rng.randbytes(rng.randint(1, 300)) if rng.random() < 0.5 else self.good_request(ep).SerializeToString()
        metadata = () if rng.random() < 0.5 else (("authorization", "Bearer not-the-token"),)
        method = rng.choice(("Act", "StartEpisode", "EndEpisode"))
        code, details = self.call(method, body, metadata, stream=method == "Act" and rng.random() < 0.3)
        return code, details, {"UNAUTHENTICATED"}, "authorization"

    def k_bad_utf8(self, rng, ep):
        code, details = self.call("Act", b"\x0a\x04ab\xff\xfe" + b"\x10\x00")
        return code, details, {"INVALID_ARGUMENT"}, "request"

    def k_long_episode_id(self, rng, ep):
        req = pb.ActRequest(episode_id="e" * 20_000, step=0, observation=self.observation())
        code, details = self.call("Act", req, stream=rng.random() < 0.3)
        return code, details, {"NOT_FOUND"}, "episode_id"

    def k_long_camera(self, rng, ep):
        req = self.good_request(ep)
        req.observation.images[0].camera = "c" * 20_000
        code, details = self.call("Act", req)
        return code, details, {"INVALID_ARGUMENT"}, "observation.images"

    def k_big_proprio(self, rng, ep):
        proprio = [0.0] * self.info.proprio_dim
        proprio[rng.randrange(len(proprio))] = rng.choice((3.4e38, -3.4e38, 1e6, float("nan"), float("inf")))
        req = pb.ActRequest(episode_id=ep[0], step=ep[1], observation=self.observation(proprio))
        code, details = self.call("Act", req)
        return code, details, {"INVALID_ARGUMENT"}, "observation.proprio"

    def k_proprio_count(self, rng, ep):
        req = pb.ActRequest(episode_id=ep[0], step=ep[1], observation=self.observation([0.0] * rng.randint(0, 20)))
        if len(req.observation.proprio) == self.info.proprio_dim:
            req.observation.proprio.append(0.0)
        code, details = self.call("Act", req)
        return code, details, {"INVALID_ARGUMENT"}, "observation.proprio"

    def k_bad_image(self, rng, ep):
        req = self.good_request(ep)
        img = req.observation.images[0]
        choice = rng.randrange(4)
        if choice == 0:
            img.encoding, img.data = rng.choice((pb.Image.PNG, pb.Image.JPEG)), rng.randbytes(rng.randint(0, 500))
        elif choice == 1:
            img.height = rng.randint(0, 4096)
        elif choice == 2:
            img.data = img.data[: rng.randint(0, len(img.data) - 1)]
        else:
            img.encoding = rng.choice((0, 7, 99))
        code, details = self.call("Act", req)
        return code, details, {"INVALID_ARGUMENT"}, "observation.images"

    def k_step_out_of_order(self, rng, ep):
        req = self.good_request(ep)
        req.step = ep[1] + rng.randint(1, 1000)
        code, details = self.call("Act", req)
        return code, details, {"FAILED_PRECONDITION"}, "step"

    def k_bad_start(self, rng, ep):
        req = rng.choice(
            (
                pb.StartEpisodeRequest(instruction=""),
                pb.StartEpisodeRequest(instruction="x" * 3000),
                pb.StartEpisodeRequest(instruction="open", episode_id="/" * rng.randint(1, 20_000)),
            )
        )
        code, details = self.call("StartEpisode", req)
        return code, details, {"INVALID_ARGUMENT"}, "instruction" if not req.HasField("episode_id") else "episode_id"

    def k_end_unknown(self, rng, ep):
        req = pb.EndEpisodeRequest(episode_id=rng.choice(("", "nope", "x" * 20_000)))
        code, details = self.call("EndEpisode", req)
        return code, details, {"NOT_FOUND"}, "episode_id"

    def k_over_limit(self, rng, ep):
        req = self.good_request(ep)
        req.observation.images[0].data = bytes(MAX_MESSAGE_BYTES + rng.randint(1, MAX_MESSAGE_BYTES // 2))
        code, details = self.call("Act", req)
        return code, details, {"RESOURCE_EXHAUSTED"}, "max_message_bytes"

    def k_good_step(self, rng, ep):
        code, details = self.call("Act", self.good_request(ep))
        if code == "OK":
            ep[1] += 1
        return code, details, {"OK"}, ""


KINDS = [name[2:] for name in vars(Fuzzer) if name.startswith("k_")]


def scrape(port: int) -> dict[str, float]:
    """slotvla_requests_total per method from the server's /metrics."""
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line.startswith("slotvla_requests_total{"):
            method = line.split('method="', 1)[1].split('"', 1)[0]
            out[method] = float(line.rsplit(" ", 1)[1])
    return out


def oversized(fuzzer: Fuzzer, n: int) -> tuple[Counter, int]:
    """`n` Acts of about 1.25 x max_message_bytes, every other one without the token -> (codes, bytes each)."""
    codes: Counter = Counter()
    ep = [fuzzer.start(), 0]
    req = fuzzer.good_request(ep)
    req.observation.images[0].data = bytes(MAX_MESSAGE_BYTES + MAX_MESSAGE_BYTES // 4)
    body = req.SerializeToString()
    for i in range(n):
        code, _ = fuzzer.call("Act", body, metadata=AUTH if i % 2 else ())
        codes[code] += 1
    return codes, len(body)


def run(requests: int, n_oversized: int, seed: int, threads: int, checkpoint: Path | None) -> dict:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="slotvla-fuzz-") as tmp:
        folder = Path(tmp)
        if checkpoint is None:
            from slotvla.cli import main as slotvla_main

            checkpoint = folder / "ckpt"
            with contextlib.redirect_stdout(sys.stderr):  # stdout carries the JSON only
                made = slotvla_main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(checkpoint)])
            if made != 0:
                raise RuntimeError("slotvla init failed")
        log_path = folder / "server.log"
        with start_server(checkpoint, log_path) as served:
            proc = served.process
            server = psutil.Process(proc.pid)
            rss = {"start": server.memory_info().rss / 2**20}
            options = [("grpc.max_send_message_length", 64 * 2**20), ("grpc.max_receive_message_length", 64 * 2**20)]
            with grpc.insecure_channel(served.target, options=options) as channel:
                stub = pb_grpc.PolicyServiceStub(channel)
                info = stub.GetModelInfo(pb.GetModelInfoRequest(), metadata=AUTH, timeout=30)
                fuzzer = Fuzzer(channel, info, seed)
                fuzzer.calls["GetModelInfo"] += 1
                codes: Counter = Counter()
                violations: list[dict] = []
                violation_count = 0
                lock = threading.Lock()

                def worker(index: int, count: int) -> None:
                    nonlocal violation_count
                    rng = random.Random(seed * 1000 + index)
                    ep = [fuzzer.start(), 0]
                    for _ in range(count):
                        kind, code, details, allowed, word = fuzzer.one(rng, ep)
                        problems = []
                        if code not in allowed:
                            problems.append(f"code {code}, expected one of {sorted(allowed)}")
                        if len(details.encode()) >= MAX_DETAILS:
                            problems.append(f"message is {len(details.encode())} bytes")
                        if code != "OK" and word and word not in details:
                            problems.append(f"message does not name {word!r}")
                        if code not in ("OK", "RESOURCE_EXHAUSTED") and not details:
                            problems.append("empty message")
                        with lock:
                            codes[code] += 1
                            if problems:
                                violation_count += 1
                                if len(violations) < 20:
                                    violations.append(
                                        {"kind": kind, "code": code, "details": details[:300], "problems": problems}
                                    )

                per_thread = [requests // threads + (1 if i < requests % threads else 0) for i in range(threads)]
                with ThreadPoolExecutor(threads) as pool:
                    for f in [pool.submit(worker, i, n) for i, n in enumerate(per_thread)]:
                        f.result()
                rss["before_oversized"] = server.memory_info().rss / 2**20
                over, over_bytes = oversized(fuzzer, n_oversized)
                rss["after_oversized"] = server.memory_info().rss / 2**20
                time.sleep(2.0)
                rss["after_idle"] = server.memory_info().rss / 2**20
                ep = [fuzzer.start(), 0]
                still_serving = fuzzer.call("Act", fuzzer.good_request(ep))[0] == "OK"
            counted = scrape(served.metrics_port)
            sent = dict(fuzzer.calls)
            uncounted = {m: n - counted.get(m, 0.0) for m, n in sent.items() if counted.get(m, 0.0) != n}
            crashes = int(proc.poll() is not None or not still_serving)
        log = log_path.read_text()
    return {
        "requests": requests,
        "codes": dict(sorted(codes.items())),
        "violation_count": violation_count,
        "violations": violations,
        "calls_sent": dict(sorted(sent.items())),
        "uncounted_calls": uncounted,
        "tracebacks": log.count("Traceback"),
        "crashes": crashes,
        "oversized": {"requests": n_oversized, "codes": dict(over), "bytes_each": over_bytes},
        "rss_mb": {k: round(v, 1) for k, v in rss.items()},
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--requests", type=int, default=20_000, help="hostile calls to send (default 20000)")
    p.add_argument("--oversized", type=int, default=2000, help="over-limit Acts for the RSS check (default 2000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=8, help="client threads sending at once (default 8)")
    p.add_argument("--checkpoint", type=Path, help="serve this checkpoint instead of a fresh tiny one")
    p.add_argument("--json", action="store_true", help="print one JSON object (else indented JSON)")
    args = p.parse_args()
    if args.requests < 0 or args.oversized < 0 or args.threads < 1:
        p.error("expected --requests >= 0, --oversized >= 0 and --threads >= 1")
    report = run(args.requests, args.oversized, args.seed, args.threads, args.checkpoint)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
