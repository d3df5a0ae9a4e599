"""`Transport`: one channel to a policy server and the rules every call on it follows.

The token, a deadline on every call (`timeout_s`), retries on UNAVAILABLE only, and the episode's
routing key (routing.py). `PolicyClient` makes one and hands it to each `Episode` and `StreamedEpisode`
it opens, so an episode calls the server through it and needs nothing else of the client.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import grpc

from ._proto import policy_pb2 as pb
from ._proto import policy_pb2_grpc as pb_grpc
from .errors import PolicyError
from .routing import with_episode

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


class Transport:
    """A channel to `target` ("host:port") with its token, per-call deadline and retry budget; safe to
    share between threads. `stub` is the generated `PolicyServiceStub`, for calls beyond `call`."""

    def __init__(
        self,
        target: str,
        token: str | None = None,
        tls: bool | str | os.PathLike | bytes | None = None,
        timeout_s: float = 10.0,
        retries: int = 3,
        tls_server_name: str | None = None,
    ) -> None:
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
        self.stub = pb_grpc.PolicyServiceStub(self._channel)

    def call(self, rpc: str, request, retry: bool = True, episode_id: str | None = None):
        """One unary call of `rpc` ("Act", "EndEpisode", ...) with the deadline and token (and
        `episode_id`'s routing key); UNAVAILABLE retried with backoff if `retry`. Raises PolicyError."""
        method = getattr(self.stub, rpc)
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

    def stream_episode(self, requests: Iterator[pb.ActRequest], episode_id: str, deadline_s: float):
        """Open one `StreamEpisode` call for `episode_id`, reading `requests` on gRPC's thread, with one
        deadline for the whole call -> the iterator of its `ActResponse`s (raises grpc.RpcError)."""
        return self.stub.StreamEpisode(requests, timeout=deadline_s, metadata=with_episode(self._metadata, episode_id))

    def wait_until_ready(self, timeout_s: float = 30.0) -> None:
        """Block until the channel connects (raises PolicyError UNAVAILABLE after `timeout_s`)."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout_s)
        except grpc.FutureTimeoutError:
            raise PolicyError(grpc.StatusCode.UNAVAILABLE, f"no connection to {self.target} in {timeout_s} s") from None

    def close(self) -> None:
        """Close the channel."""
        self._channel.close()
