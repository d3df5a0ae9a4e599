"""`PolicyClient` and `Episode`: the blocking Python client of `slotvla.v1.PolicyService`.

Every call carries a deadline (`timeout_s`). Only what is safe is retried, and only on UNAVAILABLE
(the connection failed or the server is draining): `StartEpisode` is sent with an episode id made
here, so a retry reopens the same episode; a retried `Act` re-sends the same step, which the server
answers from its cache without advancing the episode; `EndEpisode` and `GetModelInfo` change nothing
twice. gRPC channels do not survive a fork: make the client inside the process that uses it.
`stream_episode` sends an episode's steps on one `StreamEpisode` call instead: cheaper per step, one
deadline for the episode and no retries (slotvla_client.streamed). Every call of an episode carries
its id as `slotvla-episode` metadata, so a load balancer can keep it on one replica (routing.py). The
channel and these rules are the `Transport` (transport.py) the client shares with its episodes.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Mapping

import grpc
import numpy as np

from ._proto import policy_pb2 as pb
from .errors import PolicyError
from .messages import act_request
from .results import ActResult
from .streamed import StreamedEpisode
from .transport import Transport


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
        self.transport = Transport(target, token, tls, timeout_s, retries, tls_server_name)  # shared with episodes

    @property
    def target(self) -> str:
        """The server's "host:port"."""
        return self.transport.target

    @property
    def timeout_s(self) -> float:
        """The deadline of every unary call, seconds."""
        return self.transport.timeout_s

    @property
    def retries(self) -> int:
        """How often a call that met UNAVAILABLE is sent again."""
        return self.transport.retries

    # -- public API ---------------------------------------------------------------------------------

    def model_info(self) -> pb.ModelInfo:
        """The served model's `ModelInfo`: variant, cameras, image_size, proprio_dim, tokens, GFLOPs..."""
        return self.transport.call("GetModelInfo", pb.GetModelInfoRequest())

    def start_episode(self, instruction: str, seed: int | None = None, episode_id: str | None = None) -> Episode:
        """Open an episode on the server; use it as a context manager so that it is always ended."""
        return Episode(self.transport, self._start(instruction, seed, episode_id))

    def stream_episode(
        self, instruction: str, seed: int | None = None, episode_id: str | None = None, deadline_s: float = 3600.0
    ) -> StreamedEpisode:
        """Open an episode whose steps travel on one `StreamEpisode` call, within `deadline_s` in all:
        faster per step than `start_episode`, but nothing is retried (see slotvla_client.streamed)."""
        if not deadline_s > 0:
            raise ValueError(f"deadline_s is {deadline_s}, expected a positive number of seconds")
        return StreamedEpisode(self.transport, self._start(instruction, seed, episode_id), deadline_s)

    def _start(self, instruction: str, seed: int | None, episode_id: str | None) -> pb.StartEpisodeResponse:
        # the id is made here, so a retried StartEpisode reopens the same episode, and a balancer routes
        # this first call by it to where the episode's later calls go
        episode_id = episode_id or uuid.uuid4().hex
        request = pb.StartEpisodeRequest(instruction=instruction, episode_id=episode_id)
        if seed is not None:
            request.seed = int(seed)
        return self.transport.call("StartEpisode", request, episode_id=episode_id)

    def end_episode(self, episode_id: str) -> int | None:
        """End an episode by id, e.g. one a crashed process left open -> its steps, or None when the
        server does not know it (never started, ended, expired, or another client's)."""
        try:
            request = pb.EndEpisodeRequest(episode_id=episode_id)
            return int(self.transport.call("EndEpisode", request, episode_id=episode_id).steps)
        except PolicyError as exc:
            if exc.code == grpc.StatusCode.NOT_FOUND:
                return None
            raise

    def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        """Block until the channel connects (raises PolicyError UNAVAILABLE after `timeout_s`)."""
        self.transport.wait_until_ready(timeout_s)

    def close(self) -> None:
        """Close the channel; episodes left open expire on the server after its idle TTL."""
        self.transport.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Episode:
    """One live episode on the server: call `act` once per control step, then `end` (or use `with`)."""

    def __init__(self, transport: Transport, started: pb.StartEpisodeResponse) -> None:
        self._transport = transport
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
        response = self._transport.call("Act", request, episode_id=self.episode_id)
        result = ActResult.from_proto(response, (time.perf_counter() - t0) * 1e3)
        self.step += 1
        return result

    def end(self) -> int:
        """End the episode on the server (idempotent here); returns the steps it took."""
        if self.ended:
            return self.step
        self.ended = True
        try:
            request = pb.EndEpisodeRequest(episode_id=self.episode_id)
            return int(self._transport.call("EndEpisode", request, episode_id=self.episode_id).steps)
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
