"""`PolicyServer`: the assembled gRPC server (service, health, reflection, auth, TLS, metrics, TTL).

Lifecycle: `start()` binds the port with health NOT_SERVING, warms the model up, then reports
SERVING; `drain()` (SIGTERM) reports NOT_SERVING, answers new calls UNAVAILABLE, waits for the calls
in flight (at most `grace_s`) and stops. `ServerThread` runs one on a background event loop, for
tests and for code that is not async.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import grpc
import numpy as np
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client._proto import policy_pb2_grpc as pb_grpc

from slotvla.cores import usable_cores

from .batcher import DynamicBatcher
from .interceptors import BearerTokenInterceptor, RequestDecodingInterceptor
from .metrics import ServerMetrics
from .reflection import enable_reflection
from .service import PolicyServicer, model_info
from .sessions import SessionStore
from .settings import ServerSettings
from .torch_threads import ThreadPlan, measure_thread_plan, zero_input_step

log = logging.getLogger("slotvla_server")

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["PolicyService"].full_name  # "slotvla.v1.PolicyService"
# An episode that acted this recently may send its next step soon, so a batch waits for it (up to
# max_delay); a lone episode never waits. Long enough to cover one simulator step plus rendering.
ACTIVE_WINDOW_S = 1.0
# After the calls in flight finish, how long the drain still holds new calls before gRPC stops.
DRAIN_LINGER_S = 0.25


class PolicyServer:
    """One policy behind `slotvla.v1.PolicyService`; async, on the running event loop."""

    def __init__(self, policy, settings: ServerSettings) -> None:
        """`policy` is a `slotvla.policy.SlotVLAPolicy` (or any object with its interface)."""
        self.policy = policy
        self.settings = settings
        s = settings
        self.store = SessionStore(s.max_episodes, s.idle_ttl_s)
        self.metrics = ServerMetrics(live_episodes=lambda: len(self.store), state_bytes=self.store.nbytes)
        self.batcher = DynamicBatcher(
            policy,
            s.max_batch,
            s.max_delay_s,
            expected=lambda: self.store.active(ACTIVE_WINDOW_S),
            on_batch=self._observe_batch,
            inline_lone_steps=s.inline_lone_steps,
            # a CPU's cores belong to the step while it runs; a GPU step leaves the loop free meanwhile
            model_thread=s.device != "cpu",
        )
        self.info = model_info(
            policy.spec,
            max_batch=s.max_batch,
            max_episodes=s.max_episodes,
            max_message_bytes=s.max_message_bytes,
            idle_ttl_s=s.idle_ttl_s,
            device=s.device,
        )
        self.service = PolicyServicer(policy, self.store, self.batcher, self.metrics, self.info, s.max_message_bytes)
        self.health = health.aio.HealthServicer()
        self.port: int | None = None
        self.metrics_port: int | None = None
        self._server: grpc.aio.Server | None = None
        self._sweeper: asyncio.Task | None = None
        self._stopped = asyncio.Event()

    # -- start ------------------------------------------------------------------------------------

    def _grpc_server(self) -> grpc.aio.Server:
        s = self.settings
        # The first interceptor runs first: a call without a known token is refused before anything
        # parses its bytes; the decoding one hands the service undecodable requests as errors.
        interceptors: list[grpc.aio.ServerInterceptor] = []
        tokens = s.client_tokens()
        if tokens:
            interceptors.append(BearerTokenInterceptor(tokens, on_reject=self._count_rejected))
        interceptors.append(RequestDecodingInterceptor(s.max_message_bytes))
        # gRPC's own ceiling is twice the setting: requests between the two get the service's clearer
        # RESOURCE_EXHAUSTED message (which names max_message_bytes); larger ones never get read.
        options = [
            ("grpc.max_receive_message_length", 2 * s.max_message_bytes),
            ("grpc.max_send_message_length", 2 * s.max_message_bytes),
            ("grpc.so_reuseport", 0),  # a second server on a taken port must fail, not share it
        ]
        return grpc.aio.server(interceptors=interceptors, options=options)

    def _count_rejected(self, method: str) -> None:
        name = method.rsplit("/", 1)[-1]
        self.metrics.requests.labels(name).inc()
        self.metrics.errors.labels(name, "UNAUTHENTICATED").inc()

    async def start(self) -> None:
        """Bind, serve NOT_SERVING while warming up, then SERVING; start metrics and the TTL sweeper."""
        s = self.settings
        self.batcher.start()
        server = self._server = self._grpc_server()
        pb_grpc.add_PolicyServiceServicer_to_server(self.service, server)
        health_pb2_grpc.add_HealthServicer_to_server(self.health, server)
        enable_reflection((SERVICE_NAME, health.SERVICE_NAME), server)  # v1 and v1alpha
        for name in ("", SERVICE_NAME):
            await self.health.set(name, health_pb2.HealthCheckResponse.NOT_SERVING)
        address = f"{s.host}:{s.port}"
        if s.tls_cert is not None and s.tls_key is not None:
            creds = grpc.ssl_server_credentials([(s.tls_key.read_bytes(), s.tls_cert.read_bytes())])
            self.port = server.add_secure_port(address, creds)
        else:
            self.port = server.add_insecure_port(address)
        if not self.port:
            raise OSError(f"could not bind the gRPC port {address} (in use?)")
        await server.start()
        if s.metrics_port >= 0:
            self.metrics_port = self.metrics.serve(s.metrics_address, s.metrics_port)
        if s.torch_threads is not None and s.device == "cpu":
            # so the metrics name the count; applied now, where the model runs, so warm-up steps use it too
            self.batcher.thread_plan = ThreadPlan.fixed(s.torch_threads)
            await self.batcher.run(self.batcher.thread_plan.apply, 1)
        if s.warmup:
            await self._warmup()
        for name in ("", SERVICE_NAME):
            await self.health.set(name, health_pb2.HealthCheckResponse.SERVING)
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep_loop(), name="slotvla-sweeper")
        log.info(
            "serving %s %s on %s:%d (%s, %s), metrics on %s, max_batch=%d max_delay_ms=%g",
            self.info.variant,
            self.info.preset,
            s.host,
            self.port,
            "TLS" if s.tls_cert else "plaintext",
            f"{len(s.client_tokens())} token(s)" if s.client_tokens() else "no auth",
            f"{s.metrics_address}:{self.metrics_port}" if self.metrics_port is not None else "off",
            s.max_batch,
            s.max_delay_ms,
        )

    def _observe_batch(self, size: int, seconds: float) -> None:
        self.metrics.batch_size.observe(size)
        if self.batcher.step_threads is not None:
            self.metrics.model_step.labels(threads=str(self.batcher.step_threads)).observe(seconds)

    async def _warmup(self) -> None:
        """A few model steps at batch 1 and max_batch, so the first real call is not the slow one."""
        spec = self.policy.spec
        t0 = time.perf_counter()
        state = await self.batcher.run(self.policy.new_episode, "warm up", 0)
        for batch in sorted({1, self.settings.max_batch}):
            images = np.zeros((batch, len(spec.cameras), spec.image_size, spec.image_size, 3), np.uint8)
            proprio = np.zeros((batch, spec.proprio_dim), np.float32)
            for _ in range(2):
                await self.batcher.run(self.policy.step, [state] * batch, images, proprio)
        if self.settings.torch_threads is None and self.settings.device == "cpu":
            step = zero_input_step(self.policy, state)  # timed at 1 and max_batch rows (torch_threads)
            plan = await self.batcher.run(measure_thread_plan, step, usable_cores(), self.settings.max_batch)
            self.batcher.thread_plan = plan
            log.info("torch threads: %s", plan.describe())
        log.info("warm-up took %.2f s", time.perf_counter() - t0)

    async def _sweep_loop(self) -> None:
        while True:
            await asyncio.sleep(self.settings.sweep_interval_s)
            evicted = self.store.sweep()
            if evicted:
                self.metrics.evictions.inc(len(evicted))
                log.info("ended %d idle episode(s) after %g s without a call", len(evicted), self.store.idle_ttl_s)

    # -- stop ---------------------------------------------------------------------------------------

    async def drain(self, grace_s: float | None = None) -> None:
        """Graceful stop: NOT_SERVING, new calls UNAVAILABLE, in-flight calls finish (<= grace_s)."""
        if self._stopped.is_set():
            return
        grace = self.settings.grace_s if grace_s is None else grace_s
        t0 = time.perf_counter()
        self.service.draining = True
        await self.health.enter_graceful_shutdown()
        finished = await self.service.wait_idle(grace)
        if not finished:
            log.warning("calls still in flight after the %g s grace period; stopping anyway", grace)
        else:
            # A client that just had its last answer sends its next call within moments: held here
            # (UNAVAILABLE once the server stops), it does not race the stop, where gRPC drops it.
            await asyncio.sleep(max(0.0, min(DRAIN_LINGER_S, grace - (time.perf_counter() - t0))))
        if self._server is not None:
            stop = asyncio.ensure_future(
                self._server.stop(max(0.0, grace - (time.perf_counter() - t0)) if finished else 0)
            )
            # stop() tells gRPC core to shut down (GOAWAY) before its first await; a short sleep
            # lets the GOAWAY go out, then the calls held during the drain hear UNAVAILABLE.
            await asyncio.sleep(0.05)
            self.service.stopping.set()
            await stop
        else:
            self.service.stopping.set()
        if self._sweeper is not None:
            self._sweeper.cancel()
        await self.batcher.close()
        self.metrics.close()
        self._stopped.set()
        log.info("stopped after draining for %.2f s", time.perf_counter() - t0)

    async def wait_stopped(self) -> None:
        """Return once `drain` has finished."""
        await self._stopped.wait()


class ServerThread:
    """A `PolicyServer` on its own event loop in a daemon thread: `with ServerThread(...) as srv:`."""

    def __init__(self, policy, settings: ServerSettings) -> None:
        self.server = PolicyServer(policy, settings)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run, name="slotvla-server", daemon=True)
        self._started = threading.Event()
        self._error: BaseException | None = None

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self.server.start())
        except BaseException as exc:
            self._error = exc
            self._started.set()
            return
        self._started.set()
        self._loop.run_until_complete(self.server.wait_stopped())

    def start(self, timeout_s: float = 120.0) -> ServerThread:
        """Start and block until the server reports SERVING."""
        self._thread.start()
        if not self._started.wait(timeout_s):
            raise TimeoutError(f"the server did not start within {timeout_s} s")
        if self._error is not None:
            raise self._error
        return self

    @property
    def target(self) -> str:
        """ "127.0.0.1:PORT" of the bound gRPC port."""
        return f"127.0.0.1:{self.server.port}"

    def call(self, coro, timeout_s: float = 60.0):
        """Run a coroutine on the server's loop and wait for its result."""
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout_s)

    def stop(self, grace_s: float = 0.0) -> None:
        """Drain and stop; joins the thread."""
        if self._thread.is_alive():
            self.call(self.server.drain(grace_s), timeout_s=grace_s + 60.0)
            self._thread.join(30.0)
        if not self._loop.is_closed() and not self._thread.is_alive():
            self._loop.close()

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
