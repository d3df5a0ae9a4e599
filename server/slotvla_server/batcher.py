"""Cross-episode dynamic batching: concurrent Act calls of different episodes -> one `policy.step`.

A batch closes when it holds `max_batch` calls, when every recently active episode is already in it
(waiting longer could not add anyone: a lone episode is not delayed), when no call has joined it for
`max_delay_s`, or once it has waited as long as the last model step took. Episodes at different
steps share a batch; the policy treats each row on its own.

Why the gap and not a fixed time after the first call: on a CPU the model runs on the event loop's
thread, so calls that arrive during a step wait inside gRPC and are taken in one by one after it, at
the loop's cost per call (about 1 ms on a small VM). A batch closed a fixed 5 ms after its first call
held the 5 or 6 calls taken in by then, while the other 26 of 32 episodes' calls sat in gRPC's queue:
mean batch 5.6 and a 620 ms wait outside the batcher per call. While calls keep joining, more are
queued behind them; the batch stays open for them, but never longer than a step takes, since a call
that joins later is still answered sooner by waiting for this step than by the next one.

Every model call (steps, instruction encoding, warm-up) runs on ONE OS thread, always the same: on a
CPU the event loop's own thread, with a `model_thread` (for a GPU) one dedicated thread. Never both.
torch's OpenMP pool belongs to the thread that calls it: a second calling thread gets a second team
of workers, and with more OpenMP threads than cores libgomp cuts its spin-wait from 300,000 to 100
spins, so every parallel region of the step puts its workers to sleep and wakes them again (a futex
round trip through the hypervisor on a VM). That made a served step 4x slower than the same step in
a plain loop when lone steps ran on the loop thread and batches on a model thread. On a CPU the step
also has the cores to itself: while it runs, the loop thread does not decode the next calls beside
the OpenMP team (gRPC's own threads still take them in; they are decoded as soon as the step ends).

A lone episode's step (nobody else recently active, nothing queued) runs right away inside the
caller's own coroutine when `inline_lone_steps` is on (`step_now`): with no one to batch with, the
queue, the batching task and the future cost latency and buy nothing.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from .torch_threads import ThreadPlan


@dataclass(frozen=True)
class EpisodeStepResult:
    """One episode's share of a batched model step."""

    action: np.ndarray  # (action_dim,) float32, env units
    state: Any  # the episode's new EpisodeState
    explanation: Any  # slotvla.policy.Explanation, or None when not asked for
    language_tokens: int
    queue_ms: float  # from submit to the start of the model step
    inference_ms: float  # the whole batch's model step
    batch_size: int


@dataclass(eq=False)
class _Item:
    state: Any
    images: np.ndarray  # (n_cameras, H, W, 3) uint8
    proprio: np.ndarray  # (proprio_dim,) float32
    explain: bool
    future: asyncio.Future | None  # None for a step run at once (`step_now`)
    enqueued: float  # perf_counter() seconds


class DynamicBatcher:
    """Gathers `submit` calls into `policy.step` calls, all on one thread (see the module docstring)."""

    def __init__(
        self,
        policy,
        max_batch: int,
        max_delay_s: float,
        expected: Callable[[], int] | None = None,
        on_batch: Callable[[int, float], None] | None = None,
        inline_lone_steps: bool = True,
        model_thread: bool = False,
        thread_plan: ThreadPlan | None = None,
    ) -> None:
        """`expected()`: how many episodes might join now; `on_batch(size, seconds)` after each step;
        `model_thread`: run the model on a dedicated thread (a GPU's) instead of the event loop's;
        `thread_plan`: torch's thread count for each step's batch size (None: left as it is)."""
        if max_batch < 1:
            raise ValueError(f"max_batch is {max_batch}, expected >= 1")
        if max_delay_s < 0:
            raise ValueError(f"max_delay_s is {max_delay_s}, expected >= 0")
        self.policy = policy
        self.max_batch = max_batch
        self.max_delay_s = max_delay_s
        self._expected = expected or (lambda: max_batch)
        self._on_batch = on_batch
        self.inline_lone_steps = inline_lone_steps
        self.thread_plan = thread_plan
        self.inline_steps = 0  # lone episodes' steps run at once by `step_now`, without the queue
        self.step_threads: int | None = None  # torch threads the last model step ran with (None: no plan)
        self._pending: collections.deque[_Item] = collections.deque()
        self._step_s = 0.0  # how long the last model step took: the longest a batch waits to fill
        self._executor = ThreadPoolExecutor(1, thread_name_prefix="slotvla-model") if model_thread else None
        self._wake: asyncio.Event | None = None
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        """Start the batching loop on the running event loop."""
        self._wake = asyncio.Event()
        self._task = asyncio.get_running_loop().create_task(self._loop(), name="slotvla-batcher")

    async def close(self) -> None:
        """Stop the loop (after the step in progress) and the model thread; pending calls are cancelled."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        while self._pending:
            self._pending.popleft().future.cancel()
        if self._executor is not None:
            self._executor.shutdown(wait=True)

    async def run(self, fn: Callable[..., Any], *args) -> Any:
        """Run `fn(*args)` where the model runs, between batches (instruction encoding, warm-up)."""
        if self._executor is None:
            return fn(*args)
        # One worker: a job whose caller gave up (a StartEpisode whose client left) still runs to its
        # end before the next one starts, so two never run at once.
        return await asyncio.wrap_future(self._executor.submit(fn, *args))

    def step_now(
        self, state, images: np.ndarray, proprio: np.ndarray, explain: bool = False
    ) -> EpisodeStepResult | None:
        """A lone episode's step, run here and now, or None (then `submit`).

        It runs only when nobody could share its batch: inline steps are on, the model runs on the
        loop thread, nothing is queued and no other episode is recently active. It never awaits, so a
        caller that goes away cannot interrupt it between the step and the caller's bookkeeping.
        """
        if self._task is None:
            raise RuntimeError("DynamicBatcher.start() was not called")
        if not self._may_step_inline():
            return None
        now = time.perf_counter()
        item = _Item(state, images, proprio, explain, None, now)
        self.inline_steps += 1
        result, seconds = self._step([item])
        if self._on_batch is not None:
            self._on_batch(1, seconds)
        return self._output(result, 0, item, now, seconds, 1)

    async def submit(self, state, images: np.ndarray, proprio: np.ndarray, explain: bool = False) -> EpisodeStepResult:
        """Queue one episode's step and wait for its share of a batched `policy.step`."""
        if self._task is None or self._wake is None:
            raise RuntimeError("DynamicBatcher.start() was not called")
        item = _Item(state, images, proprio, explain, asyncio.get_running_loop().create_future(), time.perf_counter())
        self._pending.append(item)
        self._wake.set()
        return await item.future

    async def _loop(self) -> None:
        assert self._wake is not None
        while True:
            while not self._pending:
                self._wake.clear()
                await self._wake.wait()
            cap = self._pending[0].enqueued + max(self.max_delay_s, self._step_s)
            while len(self._pending) < self.max_batch and len(self._pending) < self._expected():
                deadline = min(self._pending[-1].enqueued + self.max_delay_s, cap)
                remaining = deadline - time.perf_counter()
                if remaining <= 0:
                    break
                self._wake.clear()
                try:
                    await asyncio.wait_for(self._wake.wait(), remaining)
                except TimeoutError:
                    break
            batch = [self._pending.popleft() for _ in range(min(self.max_batch, len(self._pending)))]
            batch = [it for it in batch if not it.future.done()]  # drop calls cancelled while queued
            if batch:
                await self._run(batch)

    def _may_step_inline(self) -> bool:
        """A lone step may run at once: inline steps are on, the model runs on this (the loop) thread,
        and nobody else is queued or expected."""
        return self.inline_lone_steps and self._executor is None and not self._pending and self._expected() <= 1

    def _step(self, batch: list[_Item]):
        """Stack the batch and run one policy step -> (BatchStepResult, seconds)."""
        if len(batch) == 1:  # a view: a lone step need not copy its pixels once more
            images, proprio = batch[0].images[None], batch[0].proprio[None]
        else:
            images = np.stack([it.images for it in batch])  # (B, n_cameras, H, W, 3) uint8
            proprio = np.stack([it.proprio for it in batch])  # (B, proprio_dim) float32
        self.step_threads = self.thread_plan.apply(len(batch)) if self.thread_plan is not None else None
        t0 = time.perf_counter()
        result = self.policy.step([it.state for it in batch], images, proprio, explain=any(it.explain for it in batch))
        self._step_s = time.perf_counter() - t0
        return result, self._step_s

    async def _run(self, batch: list[_Item]) -> None:
        started = time.perf_counter()
        try:
            result, seconds = await self.run(self._step, batch)
        except Exception as exc:
            if len(batch) == 1:
                if not batch[0].future.done():
                    batch[0].future.set_exception(exc)
                return
            # One bad row must not fail the others: step each alone, so only the culprit gets the error.
            for it in batch:
                await self._run([it])
            return
        if self._on_batch is not None:
            self._on_batch(len(batch), seconds)
        for i, it in enumerate(batch):
            if not it.future.done():
                it.future.set_result(self._output(result, i, it, started, seconds, len(batch)))

    @staticmethod
    def _output(result, i: int, it: _Item, started: float, seconds: float, batch_size: int) -> EpisodeStepResult:
        """Row i of a batched step's result as the EpisodeStepResult of the call that sent it."""
        explanation = None
        if it.explain and result.explanations is not None:
            explanation = result.explanations[i]
        return EpisodeStepResult(
            action=result.actions[i],
            state=result.states[i],
            explanation=explanation,
            language_tokens=int(result.language_tokens[i]),
            queue_ms=(started - it.enqueued) * 1e3,
            inference_ms=seconds * 1e3,
            batch_size=batch_size,
        )
