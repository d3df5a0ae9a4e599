"""Where workers run: local spawned processes (default), Ray actors (`--ray ADDRESS`), or threads (tests).

Each backend gives the scheduler the same `WorkerHandle`: `send(msg)`, `poll() -> [msg]`, `dead()` and
`stop()`. Messages cross process boundaries as JSON text, never as pickled objects of ours.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
from typing import Any

from slotvla_eval.config import WorkerConfig
from slotvla_eval.worker import EnvFactory, default_env_factory, worker_loop


class QueueMailbox:
    """A worker's mailbox over two in-memory queues (threads, Ray actors)."""

    def __init__(self, inbox: queue.Queue, outbox: queue.Queue):
        self.inbox, self.outbox = inbox, outbox

    def recv(self, timeout: float) -> list[dict]:
        out = []
        try:
            out.append(self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait())
            while True:
                out.append(self.inbox.get_nowait())
        except queue.Empty:
            pass
        return out

    def send(self, msg: dict) -> None:
        self.outbox.put(msg)


class PipeMailbox:
    """A worker's mailbox over a multiprocessing pipe, carrying JSON bytes."""

    def __init__(self, conn):
        self.conn = conn

    def recv(self, timeout: float) -> list[dict]:
        out = []
        if self.conn.poll(timeout):
            out.append(json.loads(self.conn.recv_bytes()))
            while self.conn.poll(0):
                out.append(json.loads(self.conn.recv_bytes()))
        return out

    def send(self, msg: dict) -> None:
        self.conn.send_bytes(json.dumps(msg).encode())


def _drain(q: queue.Queue) -> list[dict]:
    out = []
    try:
        while True:
            out.append(q.get_nowait())
    except queue.Empty:
        return out


# ---------------------------------------------------------------- local processes


def _process_main(conn, cfg_json: str, worker_id: int) -> None:
    """Entry point of a spawned worker process."""
    import os

    os.dup2(2, 1)  # LIBERO and robosuite print to stdout; the parent keeps stdout for --json
    # EOF or a broken pipe: the scheduler went away, nothing is left to report to.
    with contextlib.suppress(EOFError, BrokenPipeError, KeyboardInterrupt):
        worker_loop(WorkerConfig.from_json(cfg_json), PipeMailbox(conn), worker_id)


class ProcessWorker:
    """A worker in its own process, started with `spawn` (MuJoCo, EGL and gRPC do not survive a fork)."""

    def __init__(self, cfg: WorkerConfig, worker_id: int):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_process_main, args=(child, cfg.to_json(), worker_id),
                                   name=f"slotvla-eval-worker-{worker_id}", daemon=True)
        self.process.start()
        child.close()
        self.mailbox = PipeMailbox(self.conn)

    def send(self, msg: dict) -> None:
        # A dead process's pipe refuses writes; `dead()` reports it and its jobs are retried.
        with contextlib.suppress(BrokenPipeError, OSError):
            self.mailbox.send(msg)

    def poll(self) -> list[dict]:
        try:
            return self.mailbox.recv(0)
        except (EOFError, OSError):
            return []

    def dead(self) -> str | None:
        """None while running, else why it ended."""
        if self.process.is_alive():
            return None
        return f"worker process exited with code {self.process.exitcode}"

    def stop(self) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self.send({"type": "stop"})
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=5)
        self.conn.close()


# ---------------------------------------------------------------- threads (tests, debugging)


class ThreadWorker:
    """A worker on a thread of this process; lets tests hand in an env factory."""

    def __init__(self, cfg: WorkerConfig, worker_id: int, env_factory: EnvFactory = default_env_factory):
        self.inbox: queue.Queue = queue.Queue()
        self.outbox: queue.Queue = queue.Queue()
        mailbox = QueueMailbox(self.inbox, self.outbox)
        self.thread = threading.Thread(target=worker_loop, args=(cfg, mailbox, worker_id, env_factory, False),
                                       name=f"slotvla-eval-worker-{worker_id}", daemon=True)
        self.thread.start()

    def send(self, msg: dict) -> None:
        self.inbox.put(msg)

    def poll(self) -> list[dict]:
        return _drain(self.outbox)

    def dead(self) -> str | None:
        return None if self.thread.is_alive() else "worker thread ended"

    def stop(self) -> None:
        self.inbox.put({"type": "stop"})
        self.thread.join(timeout=30)


# ---------------------------------------------------------------- Ray actors


class _RayWorkerActor:
    """The same worker loop, on a thread of a Ray actor; the scheduler talks to it in JSON strings.

    Each result record is stamped with the Ray node that ran it (`node_id`, `node_ip`), so a run over
    a cluster shows where every episode went.
    """

    def __init__(self, cfg_json: str, worker_id: int):
        import ray

        self.node = {"node_id": ray.get_runtime_context().get_node_id(), "node_ip": ray.util.get_node_ip_address()}
        self.inbox: queue.Queue = queue.Queue()
        self.outbox: queue.Queue = queue.Queue()
        mailbox = QueueMailbox(self.inbox, self.outbox)
        cfg = WorkerConfig.from_json(cfg_json)
        self.thread = threading.Thread(target=worker_loop, args=(cfg, mailbox, worker_id), daemon=True)
        self.thread.start()

    def submit(self, msg_json: str) -> None:
        self.inbox.put(json.loads(msg_json))

    def drain(self, timeout_s: float) -> list[str]:
        out = []
        with contextlib.suppress(queue.Empty):
            out.append(self.outbox.get(timeout=timeout_s))
        out.extend(_drain(self.outbox))
        if not out and not self.thread.is_alive():
            out.append({"type": "fatal", "error": "worker thread in the Ray actor ended"})
        for m in out:
            if m["type"] == "result":
                m["record"].update(self.node)
        return [json.dumps(m) for m in out]


def connect_ray(address: str, num_cpus: int | None = None) -> None:
    """Join the Ray cluster at `address`; `local` starts a private instance with `num_cpus` CPUs."""
    import ray

    if ray.is_initialized():
        return
    env = {"env_vars": {"LP_NUM_THREADS": "1"}}
    if address == "local":
        ray.init(num_cpus=num_cpus, include_dashboard=False, runtime_env=env, log_to_driver=False)
    else:
        ray.init(address=address, runtime_env=env, log_to_driver=False)


class RayWorker:
    """A worker as a Ray actor (one CPU); crashes surface as RayActorError and count as a dead worker.

    Actors are spread over the cluster's nodes (Ray's default fills the local node to half its CPUs
    first): each runs simulators flat out, so two on one node share its cores while another node idles.
    """

    def __init__(self, cfg: WorkerConfig, worker_id: int):
        import ray

        self.ray = ray
        actor_cls = ray.remote(num_cpus=1, max_restarts=0, scheduling_strategy="SPREAD")(_RayWorkerActor)
        self.actor = actor_cls.remote(cfg.to_json(), worker_id)
        self._pending: Any = None
        self._dead: str | None = None

    def send(self, msg: dict) -> None:
        self.actor.submit.remote(json.dumps(msg))

    def poll(self) -> list[dict]:
        if self._dead:
            return []
        if self._pending is None:
            self._pending = self.actor.drain.remote(0.05)
        ready, _ = self.ray.wait([self._pending], timeout=0)
        if not ready:
            return []
        ref, self._pending = self._pending, None
        try:
            return [json.loads(m) for m in self.ray.get(ref)]
        except self.ray.exceptions.RayError as e:
            self._dead = f"Ray actor died: {type(e).__name__}: {str(e).splitlines()[0]}"
            return []

    def dead(self) -> str | None:
        return self._dead

    def stop(self) -> None:
        try:
            self.actor.submit.remote(json.dumps({"type": "stop"}))
            self.ray.get(self.actor.drain.remote(0.0), timeout=10)
        except Exception:
            pass
        self.ray.kill(self.actor)
