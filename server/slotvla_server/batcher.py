"""Cross-episode dynamic batching: concurrent Act calls of different episodes -> one `policy.step`.

A batch closes when it holds `max_batch` calls, when every recently active episode is already in it
(waiting longer could not add anyone: a lone episode is not delayed), or `max_delay_s` after its
first call arrived. The model step runs on one dedicated thread (torch releases the GIL inside its
kernels), so the event loop keeps accepting calls, and the next batch fills while this one computes.
Episodes at different steps share a batch; the policy treats each row on its own.

A lone episode's step (nobody else recently active, nothing queued, the model thread free) runs
right away on the event loop thread, inside the caller's own coroutine, when `inline_lone_steps` is on
(`step_now`). With no one to batch with, the queue, the batching task, the future and the two thread
hand-offs cost latency (each hand-off wakes a sleeping thread, and each trip through the event loop
polls gRPC's completion queue: 0.1-0.3 ms apiece on a VM) and buy nothing. A call that arrives
meanwhile waits for that one step, as it would wait for the busy model thread. Nothing steps on the
loop thread while the model thread is busy (a batch, or an instruction being encoded), so the two never
run the model at once.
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


@dataclass(frozen=True)
class StepOutput:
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
    """Gathers `submit` calls into `policy.step` calls on a single model thread."""

    def __init__(
        self,
        policy,
        max_batch: int,
        max_delay_s: float,
        expected: Callable[[], int] | None = None,
        on_batch: Callable[[int, float], None] | None = None,
        inline_lone_steps: bool = True,
    ) -> None:
        """`expected()`: how many episodes might join now; `on_batch(size, seconds)` after each step."""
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
        self.inline_steps = 0  # model steps run on the event loop thread (lone episodes)
        self._model_busy = 0  # jobs queued or running on the model thread (batches, `run` calls)
        self._pending: collections.deque[_Item] = collections.deque()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slotvla-model")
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
        self._executor.shutdown(wait=True)

    async def run(self, fn: Callable[..., Any], *args) -> Any:
        """Run `fn(*args)` on the model thread, between batches (instruction encoding, warm-up)."""
        return await self._on_model_thread(fn, *args)

    async def _on_model_thread(self, fn: Callable[..., Any], *args) -> Any:
        loop = asyncio.get_running_loop()
        self._model_busy += 1
        job = self._executor.submit(fn, *args)
        # Counted free only once the job has really finished: a cancelled caller (a StartEpisode whose
        # client gave up) does not stop the thread, and no inline step may run beside it meanwhile.
        job.add_done_callback(lambda _: self._release(loop))
        return await asyncio.wrap_future(job)

    def _release(self, loop: asyncio.AbstractEventLoop) -> None:
        with contextlib.suppress(RuntimeError):  # the loop closed before the job ended: nothing to count
            loop.call_soon_threadsafe(self._model_done)

    def _model_done(self) -> None:
        self._model_busy -= 1

    def step_now(self, state, images: np.ndarray, proprio: np.ndarray, explain: bool = False) -> StepOutput | None:
        """A lone episode's step, run here and now on the event loop thread, or None (then `submit`).

        It runs only when nobody could share its batch: inline steps are on, nothing is queued, the
        model thread is free and no other episode is recently active. It never awaits, so a caller
        that goes away cannot interrupt it between the step and the caller's bookkeeping.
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

    async def submit(self, state, images: np.ndarray, proprio: np.ndarray, explain: bool = False) -> StepOutput:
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
            deadline = self._pending[0].enqueued + self.max_delay_s
            while len(self._pending) < self.max_batch and len(self._pending) < self._expected():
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
                await self._run(batch, inline=self._lone(batch))

    def _may_step_inline(self) -> bool:
        """A lone step may run on the loop thread now: inline steps are on, nobody else is queued or
        expected, and the model thread is free (a step must never run beside it)."""
        return self.inline_lone_steps and not self._pending and not self._model_busy and self._expected() <= 1

    def _lone(self, batch: list[_Item]) -> bool:
        """True when this batch (just taken off the queue) is one call that may step on the loop thread."""
        return len(batch) == 1 and self._may_step_inline()

    def _step(self, batch: list[_Item]):
        """Stack the batch and run one policy step -> (StepResult, seconds); on the model or loop thread."""
        images = np.stack([it.images for it in batch])  # (B, n_cameras, H, W, 3) uint8
        proprio = np.stack([it.proprio for it in batch])  # (B, proprio_dim) float32
        t0 = time.perf_counter()
        result = self.policy.step([it.state for it in batch], images, proprio, explain=any(it.explain for it in batch))
        return result, time.perf_counter() - t0

    async def _run(self, batch: list[_Item], inline: bool = False) -> None:
        started = time.perf_counter()
        try:
            if inline:
                self.inline_steps += 1
                result, seconds = self._step(batch)
            else:
                result, seconds = await self._on_model_thread(self._step, batch)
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
    def _output(result, i: int, it: _Item, started: float, seconds: float, batch_size: int) -> StepOutput:
        """Row i of a batched step's result as the StepOutput of the call that sent it."""
        explanation = None
        if it.explain and result.explanations is not None:
            explanation = result.explanations[i]
        return StepOutput(
            action=result.actions[i],
            state=result.states[i],
            explanation=explanation,
            language_tokens=int(result.language_tokens[i]),
            queue_ms=(started - it.enqueued) * 1e3,
            inference_ms=seconds * 1e3,
            batch_size=batch_size,
        )
