"""`StreamedEpisode`: an episode whose steps travel on one `StreamEpisode` call instead of one `Act` each.

A unary `Act` opens a new HTTP/2 stream per step: headers, a deadline, a server task. On one open stream
a step is one message each way, which on this project's 2-vCPU VM took ~0.4 ms off every step (the
README's serving benchmark, `slotvla bench --stream`). What it gives up:

- one deadline for the whole episode (`deadline_s`), not one per step;
- no retries: the server ends the episode when its stream ends, so a broken connection, and also a step
  the server refuses (INVALID_ARGUMENT and the like), ends the episode. Open a new one to go on.

Use `Episode` (unary `Act`) where steps must survive a reconnect; use this beside a robot that streams.
A silent server holds `act` for up to `deadline_s`. One thread per `StreamedEpisode`: its steps are
ordered messages on one call (the `PolicyClient` and `Transport` under it may be shared).
"""

from __future__ import annotations

import contextlib
import queue
import time
import weakref
from collections.abc import Mapping

import grpc
import numpy as np

from ._proto import policy_pb2 as pb
from .errors import PolicyError
from .messages import act_request
from .results import ActResult
from .transport import Transport

_END = object()  # put on the request queue: the client half-closes the stream


class StreamedEpisode:
    """One live episode on one `StreamEpisode` call: `act` once per control step, then `end` (or `with`)."""

    def __init__(self, transport: Transport, started: pb.StartEpisodeResponse, deadline_s: float) -> None:
        self._transport = transport
        self.episode_id: str = started.episode_id
        self.seed: int = int(started.seed)
        self.model_info: pb.ModelInfo = started.model_info
        self.idle_ttl_s: float = float(started.idle_ttl_s)
        self.step = 0  # the next step to send
        self.ended = False
        # gRPC reads the requests on its own thread, from this blocking iterator
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._responses = transport.stream_episode(iter(self._requests.get, _END), self.episode_id, deadline_s)
        # dropped without end(): the call is cancelled by gRPC, and its request thread must not wait forever
        weakref.finalize(self, self._requests.put, _END)

    def act(
        self,
        images: Mapping[str, np.ndarray],
        proprio,
        explain: bool = False,
        encoding: str = "raw",
        jpeg_quality: int = 95,
    ) -> ActResult:
        """Send one step: {camera: upright (H, W, 3) uint8 RGB}, (proprio_dim,) floats -> ActResult.

        A refused step raises PolicyError and ends the episode (see the module docstring)."""
        if self.ended:
            raise PolicyError(grpc.StatusCode.FAILED_PRECONDITION, f"episode {self.episode_id} was ended")
        request = act_request(self.episode_id, self.step, images, proprio, explain, encoding, jpeg_quality)
        t0 = time.perf_counter()
        self._requests.put(request)
        try:
            response = next(self._responses)
        except grpc.RpcError as exc:
            self._close()
            code, details = PolicyError.status_of(exc)
            raise PolicyError(code, f"{details} (the stream is closed and episode {self.episode_id} ended)") from None
        except StopIteration:
            self._close()
            raise PolicyError(
                grpc.StatusCode.INTERNAL, f"the server closed the stream of episode {self.episode_id} without an answer"
            ) from None
        except BaseException:  # e.g. KeyboardInterrupt: an answer may still come, and would be read as the next
            self._responses.cancel()
            self._close()
            raise
        if response.step != self.step:
            self._responses.cancel()
            self._close()
            raise PolicyError(
                grpc.StatusCode.INTERNAL, f"the stream answered step {response.step} to step {self.step}; it is closed"
            )
        result = ActResult.from_proto(response, (time.perf_counter() - t0) * 1e3)
        self.step += 1
        return result

    def end(self) -> int:
        """Close the stream, which ends the episode on the server (idempotent); returns the steps taken."""
        if not self.ended:
            self._close()
        return self.step

    def _close(self) -> None:
        """Half-close, then wait for the server's status: once this returns, the episode has ended there."""
        self.ended = True
        self._requests.put(_END)  # also frees gRPC's request thread after a failure
        with contextlib.suppress(grpc.RpcError):
            for _ in self._responses:  # nothing is left to read; this waits for the end of the call
                pass
        if self.step == 0:
            # the server learns which episode a stream carries from its first step: none was answered, so
            # end the episode by name (a first step that failed may have ended it already)
            with contextlib.suppress(PolicyError):
                request = pb.EndEpisodeRequest(episode_id=self.episode_id)
                self._transport.call("EndEpisode", request, episode_id=self.episode_id)

    def __enter__(self) -> StreamedEpisode:
        return self

    def __exit__(self, *exc) -> None:
        self.end()

    def __repr__(self) -> str:
        return f"StreamedEpisode(id={self.episode_id!r}, step={self.step}, ended={self.ended})"
