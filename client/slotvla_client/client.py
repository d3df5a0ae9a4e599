"""`PolicyClient` and `Episode`: the blocking Python client of `slotvla.v1.PolicyService`.

Every call carries a deadline (`timeout_s`). Only what is safe is retried, and only on UNAVAILABLE
(the connection failed or the server is draining): `StartEpisode` is sent with an episode id made
here, so a retry reopens the same episode; a retried `Act` re-sends the same step, which the server
answers from its cache without advancing the episode; `EndEpisode` and `GetModelInfo` change nothing
twice. gRPC channels do not survive a fork: make the client inside the process that uses it.
`stream_episode` sends an episode's steps on one `StreamEpisode` call instead: cheaper per step, one
deadline for the episode and no retries (slotvla_client.streamed). Every call of an episode carries
its id as `slotvla-episode` metadata, so a load balancer can keep it on one replica (routing.py).
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TypeVar

import grpc
import numpy as np

from ._proto import policy_pb2 as pb
from ._proto import policy_pb2_grpc as pb_grpc
from .errors import PolicyError
from .images import act_request
from .results import ActResult
from .routing import with_episode
from .streamed import StreamedEpisode

T = TypeVar("T")

# Client-side ceiling only; the server enforces its own (ModelInfo.max_message_bytes) with a clear error.
_CLIENT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024


def _credentials(tls: bool | str | os.PathLike | bytes | None) -> grpc.ChannelCredentials | None:
    """None/False: plaintext; True: the system's roots; a path or PEM bytes: that CA certificate."""
    if tls is None or tls is False:
        return None
    if tls is True:
        return grpc.ssl_channel_credentials()
    pem = tls if isinstance(tls, bytes) else Path(tls).read_bytes()
    return grpc.ssl_channel_credentials(root_certificates=pem)


class PolicyClient:
    """A connection to one policy server; cheap calls, one channel, safe to share between threads."""

    def __init__(
        self,
        target: str,
        token: str | None = None,
        tls: bool | str | os.PathLike | bytes | None = None,
        timeout_s: float = 10.0,
        retries: int = 3,
        tls_server_name: str | None = None,
    ) -> None:
        """Open a channel to `target` ("host:port"); `token` is sent as `authorization: Bearer`."""
        if timeout_s <= 0:
            raise ValueError(f"timeout_s is {timeout_s}, expected a positive number of seconds")
        if retries < 0:
            raise ValueError(f"retries is {retries}, expected >= 0")
        self.target = target
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        options = [
            ("grpc.max_send_message_length", _CLIENT_MAX_MESSAGE_BYTES),
            ("grpc.max_receive_message_length", _CLIENT_MAX_MESSAGE_BYTES),
        ]
        if tls_server_name:
            options.append(("grpc.ssl_target_name_override", tls_server_name))
        creds = _credentials(tls)
        if creds is None:
            self._channel = grpc.insecure_channel(target, options=options)
        else:
            self._channel = grpc.secure_channel(target, creds, options=options)
        self._stub = pb_grpc.PolicyServiceStub(self._channel)

    # -- plumbing -----------------------------------------------------------------------------------

    def _call(self, method: Callable[..., T], request, retry: bool = True, episode_id: str | None = None) -> T:
        """One unary call with the deadline and token (and `episode_id`'s routing key); UNAVAILABLE
        retried with backoff if `retry`."""
        attempts = 1 + (self.retries if retry else 0)
        metadata = with_episode(self._metadata, episode_id) if episode_id else self._metadata
        for attempt in range(attempts):
            try:
                return method(request, timeout=self.timeout_s, metadata=metadata)
            except grpc.RpcError as exc:
                code, details = PolicyError.status_of(exc)
                # After a lost connection the first attempt may still be computing on the server: the
                # retry then hears "in flight" and waits for that answer, which the next retry replays.
                retriable = code == grpc.StatusCode.UNAVAILABLE or (
                    attempt > 0 and code == grpc.StatusCode.FAILED_PRECONDITION and "in flight" in details
                )
                if retriable and attempt + 1 < attempts:
                    time.sleep(min(0.05 * 4**attempt, 1.0))
                    continue
                raise PolicyError(code, details) from None
        raise AssertionError("unreachable")

    # -- public API ---------------------------------------------------------------------------------

    def model_info(self) -> pb.ModelInfo:
        """The served model's `ModelInfo`: variant, cameras, image_size, proprio_dim, tokens, GFLOPs..."""
        return self._call(self._stub.GetModelInfo, pb.GetModelInfoRequest())

    def start_episode(self, instruction: str, seed: int | None = None, episode_id: str | None = None) -> Episode:
        """Open an episode on the server; use it as a context manager so that it is always ended."""
        return Episode(self, self._start(instruction, seed, episode_id))

    def stream_episode(
        self, instruction: str, seed: int | None = None, episode_id: str | None = None, deadline_s: float = 3600.0
    ) -> StreamedEpisode:
        """Open an episode whose steps travel on one `StreamEpisode` call, within `deadline_s` in all:
        faster per step than `start_episode`, but nothing is retried (see slotvla_client.streamed)."""
        if not deadline_s > 0:
            raise ValueError(f"deadline_s is {deadline_s}, expected a positive number of seconds")
        return StreamedEpisode(self, self._start(instruction, seed, episode_id), deadline_s)

    def _start(self, instruction: str, seed: int | None, episode_id: str | None) -> pb.StartEpisodeResponse:
        # the id is made here, so a retried StartEpisode reopens the same episode, and a balancer routes
        # this first call by it to where the episode's later calls go
        episode_id = episode_id or uuid.uuid4().hex
        request = pb.StartEpisodeRequest(instruction=instruction, episode_id=episode_id)
        if seed is not None:
            request.seed = int(seed)
        return self._call(self._stub.StartEpisode, request, episode_id=episode_id)

    def end_episode(self, episode_id: str) -> int | None:
        """End an episode by id, e.g. one a crashed process left open -> its steps, or None when the
        server does not know it (never started, ended, expired, or another client's)."""
        try:
            request = pb.EndEpisodeRequest(episode_id=episode_id)
            return int(self._call(self._stub.EndEpisode, request, episode_id=episode_id).steps)
        except PolicyError as exc:
            if exc.code == grpc.StatusCode.NOT_FOUND:
                return None
            raise

    def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        """Block until the channel connects (raises PolicyError UNAVAILABLE after `timeout_s`)."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout_s)
        except grpc.FutureTimeoutError:
            raise PolicyError(grpc.StatusCode.UNAVAILABLE, f"no connection to {self.target} in {timeout_s} s") from None

    def close(self) -> None:
        """Close the channel; episodes left open expire on the server after its idle TTL."""
        self._channel.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Episode:
    """One live episode on the server: call `act` once per control step, then `end` (or use `with`)."""

    def __init__(self, client: PolicyClient, started: pb.StartEpisodeResponse) -> None:
        self._client = client
        self.episode_id: str = started.episode_id
        self.seed: int = int(started.seed)
        self.model_info: pb.ModelInfo = started.model_info
        self.idle_ttl_s: float = float(started.idle_ttl_s)
        self.step = 0  # the next step to send; advances only when the server answered it
        self.ended = False

    def act(
        self,
        images: Mapping[str, np.ndarray],
        proprio,
        explain: bool = False,
        encoding: str = "raw",
        jpeg_quality: int = 95,
    ) -> ActResult:
        """Send one step: {camera: upright (H, W, 3) uint8 RGB}, (proprio_dim,) floats -> ActResult."""
        if self.ended:
            raise PolicyError(grpc.StatusCode.FAILED_PRECONDITION, f"episode {self.episode_id} was ended")
        request = act_request(self.episode_id, self.step, images, proprio, explain, encoding, jpeg_quality)
        t0 = time.perf_counter()
        response = self._client._call(self._client._stub.Act, request, episode_id=self.episode_id)
        result = ActResult.from_proto(response, (time.perf_counter() - t0) * 1e3)
        self.step += 1
        return result

    def end(self) -> int:
        """End the episode on the server (idempotent here); returns the steps it took."""
        if self.ended:
            return self.step
        self.ended = True
        try:
            return int(
                self._client._call(
                    self._client._stub.EndEpisode,
                    pb.EndEpisodeRequest(episode_id=self.episode_id),
                    episode_id=self.episode_id,
                ).steps
            )
        except PolicyError as exc:
            if exc.code == grpc.StatusCode.NOT_FOUND:  # already expired, or a retry ended it first
                return self.step
            raise

    def __enter__(self) -> Episode:
        return self

    def __exit__(self, *exc) -> None:
        self.end()

    def __repr__(self) -> str:
        return f"Episode(id={self.episode_id!r}, step={self.step}, ended={self.ended})"
