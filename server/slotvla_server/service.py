"""`slotvla.v1.PolicyService` on `grpc.aio`: episodes, exactly-once steps, batched inference.

Every rpc goes through `_guard`, the one place where exceptions become status codes (see
errors.status_of) and where calls are counted for metrics and for draining at shutdown.
"""

from __future__ import annotations

import asyncio
import re
import secrets
import time
from collections.abc import Awaitable, Callable
from typing import Any

from slotvla_client._proto import policy_pb2 as pb
from slotvla_client._proto import policy_pb2_grpc as pb_grpc

from .batcher import DynamicBatcher, EpisodeStepResult
from .errors import (
    Draining,
    EpisodeBusy,
    InvalidArgument,
    ServingError,
    StepOutOfOrder,
    shown,
    status_of,
)
from .interceptors import current_client
from .metrics import ServerMetrics
from .observations import ObservationSpec, decode_observation
from .sessions import Session, SessionStore

_EPISODE_ID = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")
MAX_INSTRUCTION_BYTES = 2048


def _retrieve(task: asyncio.Task) -> None:
    if not task.cancelled():
        task.exception()


def model_info(spec, *, max_batch: int, max_episodes: int, max_message_bytes: int, idle_ttl_s: float, device: str):
    """A `ModelInfo` message from the policy's PolicySpec and the server's limits."""
    return pb.ModelInfo(
        variant=spec.variant,
        preset=spec.preset,
        cameras=list(spec.cameras),
        image_size=spec.image_size,
        proprio_dim=spec.proprio_dim,
        proprio_meaning=spec.proprio_meaning,
        action_dim=spec.action_dim,
        action_meaning=spec.action_meaning,
        object_tokens=spec.object_tokens,
        relation_tokens=spec.relation_tokens,
        dense_tokens=spec.dense_tokens,
        language_tokens_max=spec.language_tokens_max,
        visual_tokens_per_step=spec.visual_tokens_per_step,
        gmacs_per_step=spec.gmacs_per_step,
        gflops_per_step=spec.gflops_per_step,
        params=spec.params,
        checkpoint_digest=spec.checkpoint_digest,
        max_batch=max_batch,
        max_episodes=max_episodes,
        max_message_bytes=max_message_bytes,
        idle_ttl_s=idle_ttl_s,
        device=device,
        bases=[pb.BaseModel(role=r, path=p, digest=d) for r, p, d in getattr(spec, "bases", ())],
        compute_dtype=getattr(spec, "compute_dtype", "float32"),
        slots=getattr(spec, "num_slots", 0),
        slot_filter=getattr(spec, "slot_filter", False),
        slot_carryover=getattr(spec, "slot_carryover", False),
    )


def visual_token_counts(spec) -> tuple[int, int, int]:
    """(object, relation, dense) tokens the decoder sees per step for this variant."""
    if spec.variant == "dense":
        return 0, 0, spec.dense_tokens
    if spec.variant == "oc":
        return spec.object_tokens, 0, 0
    return spec.object_tokens, spec.relation_tokens, 0


class PolicyServicer(pb_grpc.PolicyServiceServicer):
    """The rpc handlers; handed a policy, a session store, a started batcher and metrics."""

    def __init__(
        self,
        policy,
        store: SessionStore,
        batcher: DynamicBatcher,
        metrics: ServerMetrics,
        info: pb.ModelInfo,
        max_message_bytes: int,
    ) -> None:
        self.policy = policy
        self.store = store
        self.batcher = batcher
        self.metrics = metrics
        self.info = info
        self.max_message_bytes = max_message_bytes
        spec = policy.spec
        self.obs_spec = ObservationSpec(
            tuple(spec.cameras), int(spec.image_size), int(spec.proprio_dim), tuple(getattr(spec, "proprio_range", ()))
        )
        self.tokens = visual_token_counts(spec)
        self.draining = False
        # Set once the gRPC server has begun to stop (GOAWAY sent): calls that came during the drain
        # wait for it and only then hear UNAVAILABLE (see _refuse_while_draining).
        self.stopping = asyncio.Event()
        self._calls = 0  # calls being handled now (a stream counts while one of its steps runs)
        self._idle = asyncio.Event()
        self._idle.set()

    # -- bookkeeping shared by every rpc --------------------------------------------------------------

    async def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no call is being handled (True), or `timeout_s` passed (False)."""
        if self._idle.is_set():
            return True
        try:
            await asyncio.wait_for(self._idle.wait(), timeout_s)
            return True
        except TimeoutError:
            return False

    async def _guard(self, method: str, context, fn: Callable[..., Awaitable[Any]], *args) -> Any:
        """Run one call: count it, refuse it while draining, map any failure to a status code."""
        self.metrics.requests.labels(method).inc()
        if self.draining:
            return await self._refuse_while_draining(method, context)
        self._calls += 1
        self._idle.clear()
        try:
            try:
                for arg in args:
                    if isinstance(arg, ServingError):  # a request that did not decode (interceptors.py)
                        raise arg
                return await fn(*args)
            except Exception as exc:
                code, message = status_of(exc, method)
                # Its traceback holds the frames, and with them the request (up to twice
                # max_message_bytes): dropped now, not when the garbage collector gets to the cycle.
                exc.__traceback__ = None
            # Aborted outside the except block, so the AbortError does not carry `exc` as its context.
            self.metrics.errors.labels(method, code.name).inc()
            await context.abort(code, message)
        finally:
            self._calls -= 1
            if self._calls == 0:
                self._idle.set()

    async def _refuse_while_draining(self, method: str, context) -> None:
        """UNAVAILABLE, but only once the gRPC server has begun to stop. Answered at once, a client's
        retry would come back on the same connection, and one that lands just as the server stops is
        dropped by gRPC as CANCELLED; held until then, the answer reaches the client after the
        server's GOAWAY, so the retry opens a new connection (UNAVAILABLE there too, or another
        replica) and the client sends nothing else here meanwhile. Not counted as in flight."""
        await self.stopping.wait()
        code, message = status_of(
            Draining("the server is shutting down and takes no new calls; retry on another replica")
        )
        self.metrics.errors.labels(method, code.name).inc()
        await context.abort(code, message)

    # -- rpcs -------------------------------------------------------------------------------------------

    async def StartEpisode(self, request: pb.StartEpisodeRequest, context) -> pb.StartEpisodeResponse:
        return await self._guard("StartEpisode", context, self._start, request)

    async def Act(self, request: pb.ActRequest, context) -> pb.ActResponse:
        return await self._guard("Act", context, self._act, request)

    async def EndEpisode(self, request: pb.EndEpisodeRequest, context) -> pb.EndEpisodeResponse:
        return await self._guard("EndEpisode", context, self._end, request)

    async def GetModelInfo(self, request: pb.GetModelInfoRequest, context) -> pb.ModelInfo:
        return await self._guard("GetModelInfo", context, self._info)

    async def StreamEpisode(self, request_iterator, context):
        client = current_client.get()
        episode_id: str | None = None
        try:
            async for request in request_iterator:
                if isinstance(request, ServingError):  # bytes that are no ActRequest: _guard raises it
                    await self._guard("StreamEpisode", context, self._refuse, request)
                if episode_id is None:
                    episode_id = request.episode_id
                    if not episode_id:
                        await self._guard(
                            "StreamEpisode", context, self._refuse, "the first request's episode_id is empty"
                        )
                elif request.episode_id not in ("", episode_id):
                    await self._guard(
                        "StreamEpisode",
                        context,
                        self._refuse,
                        f"episode_id is {shown(request.episode_id)}, this stream carries episode {shown(episode_id)}",
                    )
                if not request.episode_id:
                    request.episode_id = episode_id
                yield await self._guard("StreamEpisode", context, self._stream_act, request)
        finally:
            # The stream owns its episode: when the client closes (or drops) it, the episode ends.
            if episode_id and self.store.has(episode_id, client):
                self.store.end(episode_id, client)

    # -- implementations --------------------------------------------------------------------------------

    async def _stream_act(self, request: pb.ActRequest) -> pb.ActResponse:
        """A streamed step: as `_act`, but a failure ends the stream's episode before the status goes out
        (`_guard` sends it), so a client that has the error knows the episode is gone."""
        try:
            return await self._act(request)
        except BaseException:
            client = current_client.get()
            if self.store.has(request.episode_id, client):
                self.store.end(request.episode_id, client)
            raise

    async def _refuse(self, message: str) -> None:
        raise InvalidArgument(message)

    async def _info(self) -> pb.ModelInfo:
        return self.info

    async def _start(self, request: pb.StartEpisodeRequest) -> pb.StartEpisodeResponse:
        instruction = request.instruction
        if not instruction.strip():
            raise InvalidArgument("instruction is empty, expected the task in words, e.g. 'put the bowl on the plate'")
        if len(instruction.encode()) > MAX_INSTRUCTION_BYTES:
            raise InvalidArgument(
                f"instruction is {len(instruction.encode())} bytes, expected at most {MAX_INSTRUCTION_BYTES}"
            )
        if request.HasField("episode_id"):
            episode_id = request.episode_id
            if not _EPISODE_ID.match(episode_id):
                raise InvalidArgument(
                    f"episode_id is {shown(episode_id)}, expected 1 to 128 characters of [A-Za-z0-9._:-]"
                )
        else:
            episode_id = secrets.token_hex(16)
        seed = request.seed if request.HasField("seed") else secrets.randbits(32)
        session, created = self.store.reserve(episode_id, instruction, seed, current_client.get())
        if created:
            try:
                session.state = await self.batcher.run(self.policy.new_episode, instruction, seed)
            except BaseException:
                self.store.release(session)
                raise
        return pb.StartEpisodeResponse(
            episode_id=episode_id, seed=seed, model_info=self.info, idle_ttl_s=self.store.idle_ttl_s
        )

    async def _end(self, request: pb.EndEpisodeRequest) -> pb.EndEpisodeResponse:
        session = self.store.end(request.episode_id, current_client.get())
        return pb.EndEpisodeResponse(steps=session.step)

    async def _act(self, request: pb.ActRequest) -> pb.ActResponse:
        arrived = time.perf_counter()
        session = self.store.get(request.episode_id, current_client.get())
        step = request.step
        if session.last_response is not None and step == session.step - 1:
            # Exactly-once: the answer to a retried step is the one already given; the slots stay.
            self.metrics.replays.inc()
            replay = pb.ActResponse()
            replay.CopyFrom(session.last_response)
            replay.replayed = True
            return replay
        if session.in_flight is not None:
            raise EpisodeBusy(
                f"episode {session.episode_id!r} already has step {session.in_flight} in flight; "
                f"wait for its answer before sending step {step}"
            )
        if step != session.step:
            hint = f" (or {session.step - 1} to repeat the last answer)" if session.step > 0 else ""
            raise StepOutOfOrder(f"step is {step}, episode {session.episode_id!r} expects step {session.step}{hint}")
        images, proprio = decode_observation(request.observation, self.obs_spec)
        session.in_flight = step
        session.last_act = self.store.clock()
        try:
            out = self.batcher.step_now(session.state, images, proprio, request.want_explanation)
        except BaseException:
            self._settle(session)
            raise
        if out is not None:
            # A lone episode's step ran right here, with no await: nothing could interrupt it.
            return self._commit(session, step, out, arrived)
        # Shielded: if the caller goes away mid-step, the step still lands in the session, so the
        # client's retry of the same step gets this answer instead of a second state advance.
        task = asyncio.ensure_future(self._advance(session, step, images, proprio, request.want_explanation, arrived))
        task.add_done_callback(_retrieve)  # a caller that left never reads the task's error
        return await asyncio.shield(task)

    async def _advance(self, session: Session, step: int, images, proprio, explain: bool, arrived: float):
        try:
            out = await self.batcher.submit(session.state, images, proprio, explain)
        except BaseException:
            self._settle(session)
            raise
        return self._commit(session, step, out, arrived)

    def _settle(self, session: Session) -> None:
        """The step is over (answered or failed): no longer in flight, and just active."""
        session.in_flight = None
        # an episode just answered will likely send its next step soon: the batcher may wait for it
        session.last_act = self.store.clock()

    def _commit(self, session: Session, step: int, out: EpisodeStepResult, arrived: float) -> pb.ActResponse:
        """Store a finished step in its session (unless the episode ended meanwhile) -> the answer."""
        try:
            response = self._response(session.episode_id, step, out)
            if not session.ended:
                session.state = out.state
                session.step = step + 1
                session.last_response = response
                session.extra_bytes = response.ByteSize()
        finally:
            self._settle(session)
        m = self.metrics
        m.act_queue.observe(out.queue_ms / 1e3)
        m.act_inference.observe(out.inference_ms / 1e3)
        m.act_latency.observe(time.perf_counter() - arrived)
        m.visual_tokens.observe(sum(self.tokens))
        return response

    def _response(self, episode_id: str, step: int, out: EpisodeStepResult) -> pb.ActResponse:
        obj, rel, dense = self.tokens
        action = pb.Action(
            values=out.action.tolist(),
            tokens=pb.TokenCounts(
                object=obj,
                relation=rel,
                dense=dense,
                language=out.language_tokens,
                total=obj + rel + dense + out.language_tokens,
            ),
            timing=pb.Timing(queue_ms=out.queue_ms, inference_ms=out.inference_ms, batch_size=out.batch_size),
        )
        if out.explanation is not None:
            e = out.explanation
            action.explanation.CopyFrom(
                pb.Explanation(
                    boxes=e.boxes.reshape(-1).tolist(),
                    objectness=e.objectness.reshape(-1).tolist(),
                    relevance=e.relevance.reshape(-1).tolist(),
                    kept=[int(k) for k in e.kept.reshape(-1)],
                )
            )
        return pb.ActResponse(episode_id=episode_id, step=step, action=action)
