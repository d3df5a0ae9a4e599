"""Prometheus metrics of one server, in their own registry, served on their own port.

Names (all prefixed `slotvla_`): act_queue_seconds, act_inference_seconds, act_latency_seconds
(histograms per Act), batch_size (histogram per model step), live_episodes, episode_state_bytes
(gauges read at scrape time), visual_tokens_per_step (histogram per Act), errors_total{method,code},
requests_total{method}, evictions_total, replays_total; plus the process_* collector (RSS, CPU).
"""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, ProcessCollector, start_http_server

_LATENCY_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
_BATCH_BUCKETS = (1, 2, 4, 8, 12, 16, 24, 32, 48, 64, 128, 256)
_TOKEN_BUCKETS = (8, 16, 32, 64, 128, 256, 512, 1024)


class ServerMetrics:
    """The server's counters and histograms; a fresh registry per server, so tests can run several."""

    def __init__(self, live_episodes: Callable[[], int], state_bytes: Callable[[], int]) -> None:
        """`live_episodes()` and `state_bytes()` are read at every scrape."""
        self.registry = CollectorRegistry()
        r = self.registry
        self.act_queue = Histogram(
            "slotvla_act_queue_seconds",
            "Act: wait in the batcher before the model step",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.act_inference = Histogram(
            "slotvla_act_inference_seconds",
            "Act: the batched model step it was part of",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.act_latency = Histogram(
            "slotvla_act_latency_seconds", "Act: whole call inside the server", buckets=_LATENCY_BUCKETS, registry=r
        )
        self.batch_size = Histogram("slotvla_batch_size", "episodes per model step", buckets=_BATCH_BUCKETS, registry=r)
        # By thread count: the thread plan picks one per step from the load, and a team that runs slower
        # than one thread under some load shows here first (docs/benchmarks.md#on-another-vm).
        self.model_step = Histogram(
            "slotvla_model_step_seconds",
            "one batched model step, by the torch intra-op threads it ran with (CPU)",
            ["threads"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.visual_tokens = Histogram(
            "slotvla_visual_tokens_per_step",
            "visual tokens the decoder saw per Act",
            buckets=_TOKEN_BUCKETS,
            registry=r,
        )
        self.requests = Counter("slotvla_requests", "calls received", ["method"], registry=r)
        self.errors = Counter("slotvla_errors", "calls that failed, by status code", ["method", "code"], registry=r)
        self.evictions = Counter("slotvla_evictions", "episodes ended by the idle TTL", registry=r)
        self.replays = Counter("slotvla_replays", "retried steps answered from the cache", registry=r)
        live = Gauge("slotvla_live_episodes", "episodes currently live", registry=r)
        live.set_function(lambda: float(live_episodes()))
        mem = Gauge("slotvla_episode_state_bytes", "bytes held by live episodes' state and cached answers", registry=r)
        mem.set_function(lambda: float(state_bytes()))
        ProcessCollector(registry=r)
        self._http = None

    def serve(self, host: str, port: int) -> int:
        """Start the HTTP endpoint (`/metrics`) on a daemon thread; returns the bound port."""
        self._http, _thread = start_http_server(port, addr=host, registry=self.registry)
        return int(self._http.server_port)

    def close(self) -> None:
        """Stop the HTTP endpoint."""
        if self._http is not None:
            self._http.shutdown()
            self._http.server_close()
            self._http = None
