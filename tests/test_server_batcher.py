"""DynamicBatcher with a real tiny policy: batching, max_batch, isolation of a bad row."""

from __future__ import annotations

import asyncio
import threading
from types import SimpleNamespace

import numpy as np
import pytest
from slotvla_server.batcher import DynamicBatcher


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


def inputs(policy, seed: int):
    rng = np.random.default_rng(seed)
    spec = policy.spec
    images = rng.integers(0, 256, (len(spec.cameras), spec.image_size, spec.image_size, 3), dtype=np.uint8)
    return images, rng.normal(0, 0.1, spec.proprio_dim).astype(np.float32)


def alone(policy, state, images, proprio):
    return policy.step([state], images[None], proprio[None])


async def _with_batcher(batcher: DynamicBatcher, coro_fn):
    batcher.start()
    try:
        return await coro_fn()
    finally:
        await batcher.close()


def test_concurrent_submits_of_different_episodes_at_different_steps_form_one_batch(policy):
    states = [policy.new_episode("open the drawer", i) for i in range(4)]
    obs = [inputs(policy, i) for i in range(4)]
    # advance episode 0 by two steps and episode 1 by one, so the batch mixes steps 2, 1, 0, 0
    for _ in range(2):
        states[0] = alone(policy, states[0], *obs[0]).states[0]
    states[1] = alone(policy, states[1], *obs[1]).states[0]
    expected = [alone(policy, s, *o) for s, o in zip(states, obs, strict=True)]

    batcher = DynamicBatcher(policy, max_batch=8, max_delay_s=30.0, expected=lambda: 4)

    async def go():
        return await asyncio.gather(*(batcher.submit(s, *o) for s, o in zip(states, obs, strict=True)))

    outs = asyncio.run(_with_batcher(batcher, go))
    assert [o.batch_size for o in outs] == [4, 4, 4, 4]
    for out, ref in zip(outs, expected, strict=True):
        np.testing.assert_allclose(out.action, ref.actions[0], atol=1e-5)
        assert out.state.step == ref.states[0].step
        assert out.explanation is None and out.language_tokens > 0


def test_max_batch_splits_and_explanations_go_to_who_asked(policy):
    states = [policy.new_episode("open the drawer", i) for i in range(5)]
    obs = [inputs(policy, 10 + i) for i in range(5)]
    sizes: list[int] = []
    batcher = DynamicBatcher(
        policy, max_batch=2, max_delay_s=0.2, expected=lambda: 5, on_batch=lambda n, s: sizes.append(n)
    )

    async def go():
        return await asyncio.gather(
            *(batcher.submit(s, *o, explain=(i == 3)) for i, (s, o) in enumerate(zip(states, obs, strict=True)))
        )

    outs = asyncio.run(_with_batcher(batcher, go))
    assert sorted(sizes) == [1, 2, 2] and max(o.batch_size for o in outs) == 2
    assert [o.explanation is not None for o in outs] == [False, False, False, True, False]
    assert outs[3].explanation.boxes.shape[1] == 4


def test_a_lone_episode_is_not_held_for_the_delay(policy):
    """With expected() == 1 the batch closes at once; a 10-minute max_delay would otherwise hang."""
    state = policy.new_episode("open the drawer", 0)
    batcher = DynamicBatcher(policy, max_batch=8, max_delay_s=600.0, expected=lambda: 1)

    async def go():
        return await asyncio.wait_for(batcher.submit(state, *inputs(policy, 0)), timeout=120)

    out = asyncio.run(_with_batcher(batcher, go))
    assert out.batch_size == 1


def test_a_bad_row_fails_alone(policy):
    states = [policy.new_episode("open the drawer", i) for i in range(3)]
    obs = [inputs(policy, 20 + i) for i in range(3)]
    bad_proprio = np.zeros(policy.spec.proprio_dim + 1, np.float32)  # the policy's own check refuses it
    batcher = DynamicBatcher(policy, max_batch=8, max_delay_s=30.0, expected=lambda: 3)

    async def go():
        return await asyncio.gather(
            batcher.submit(states[0], *obs[0]),
            batcher.submit(states[1], obs[1][0], bad_proprio),
            batcher.submit(states[2], *obs[2]),
            return_exceptions=True,
        )

    outs = asyncio.run(_with_batcher(batcher, go))
    assert isinstance(outs[1], ValueError) and "proprio" in str(outs[1])
    for i in (0, 2):
        np.testing.assert_allclose(outs[i].action, alone(policy, states[i], *obs[i]).actions[0], atol=1e-5)


def test_bad_settings_are_refused(policy):
    with pytest.raises(ValueError, match="max_batch"):
        DynamicBatcher(policy, max_batch=0, max_delay_s=0.01)
    with pytest.raises(ValueError, match="max_delay_s"):
        DynamicBatcher(policy, max_batch=1, max_delay_s=-1)


@pytest.mark.parametrize("inline", [True, False])
def test_a_lone_episode_skips_the_queue_only_when_inline_is_on(policy, inline):
    state = policy.new_episode("open the drawer", 0)
    obs = [inputs(policy, 40 + k) for k in range(3)]
    ref_state, ref_actions = state, []
    for images, proprio in obs:
        r = alone(policy, ref_state, images, proprio)
        ref_state, ref_actions = r.states[0], [*ref_actions, r.actions[0]]
    batcher = DynamicBatcher(policy, max_batch=8, max_delay_s=30.0, expected=lambda: 1, inline_lone_steps=inline)

    async def go():
        s, actions = state, []
        for images, proprio in obs:  # as the service calls it
            out = batcher.step_now(s, images, proprio) or await batcher.submit(s, images, proprio)
            s, actions = out.state, [*actions, out.action]
        return actions

    actions = asyncio.run(_with_batcher(batcher, go))
    assert batcher.inline_steps == (3 if inline else 0)
    np.testing.assert_allclose(np.stack(actions), np.stack(ref_actions), atol=1e-5)


def test_steps_go_through_the_queue_when_other_episodes_are_active(policy):
    states = [policy.new_episode("open the drawer", i) for i in range(2)]
    obs = [inputs(policy, 50 + i) for i in range(2)]
    batcher = DynamicBatcher(policy, max_batch=8, max_delay_s=0.0, expected=lambda: 2)

    async def go():
        declined = batcher.step_now(states[0], *obs[0])
        return declined, await asyncio.gather(*(batcher.submit(s, *o) for s, o in zip(states, obs, strict=True)))

    declined, outs = asyncio.run(_with_batcher(batcher, go))
    assert declined is None and batcher.inline_steps == 0
    assert [o.batch_size for o in outs] == [2, 2]


class ThreadRecordingPolicy:
    """The real policy, noting which OS thread each model call ran on."""

    def __init__(self, policy) -> None:
        self.policy, self.threads = policy, []

    def step(self, *args, **kwargs):
        self.threads.append(threading.get_ident())
        return self.policy.step(*args, **kwargs)

    def new_episode(self, *args):
        self.threads.append(threading.get_ident())
        return self.policy.new_episode(*args)


@pytest.mark.parametrize("model_thread", [False, True])
def test_every_model_call_runs_on_one_thread_the_loop_s_unless_a_model_thread_is_asked_for(policy, model_thread):
    """torch's OpenMP pool is per calling thread: two stepping threads would start two teams."""
    recording = ThreadRecordingPolicy(policy)
    active = {"n": 1}
    batcher = DynamicBatcher(
        recording, max_batch=8, max_delay_s=0.01, expected=lambda: active["n"], model_thread=model_thread
    )

    async def go():
        state = await batcher.run(recording.new_episode, "open the drawer", 0)
        lone = batcher.step_now(state, *inputs(policy, 70)) or await batcher.submit(state, *inputs(policy, 70))
        active["n"] = 3
        states = [await batcher.run(recording.new_episode, "open the drawer", i) for i in (1, 2)]
        batch = await asyncio.gather(*(batcher.submit(s, *inputs(policy, 71 + i)) for i, s in enumerate(states)))
        return threading.get_ident(), lone, batch

    loop_thread, lone, batch = asyncio.run(_with_batcher(batcher, go))
    assert len(recording.threads) == 5 and len(set(recording.threads)) == 1
    assert (recording.threads[0] == loop_thread) is not model_thread
    assert lone.batch_size == 1 and [o.batch_size for o in batch] == [2, 2]
    assert batcher.inline_steps == (0 if model_thread else 1)


def test_step_now_runs_a_lone_episode_at_once_and_declines_when_it_could_batch(policy):
    state = policy.new_episode("open the drawer", 0)
    images, proprio = inputs(policy, 60)
    ref = alone(policy, state, images, proprio)
    expected = {"n": 1}
    sizes: list[int] = []
    batcher = DynamicBatcher(
        policy, max_batch=8, max_delay_s=30.0, expected=lambda: expected["n"], on_batch=lambda n, s: sizes.append(n)
    )

    async def go():
        out = batcher.step_now(state, images, proprio, explain=True)
        expected["n"] = 2  # another episode acted recently: its step may join a batch
        declined_for_company = batcher.step_now(state, images, proprio)
        expected["n"] = 1
        return out, declined_for_company

    out, declined_for_company = asyncio.run(_with_batcher(batcher, go))
    np.testing.assert_allclose(out.action, ref.actions[0], atol=1e-5)
    assert out.state.step == 1 and out.batch_size == 1 and out.explanation is not None
    assert out.queue_ms < 5.0 and out.inference_ms > 0
    assert declined_for_company is None
    assert sizes == [1] and batcher.inline_steps == 1


def test_step_now_is_off_without_inline_steps_and_needs_a_started_batcher(policy):
    state = policy.new_episode("open the drawer", 0)
    images, proprio = inputs(policy, 61)
    batcher = DynamicBatcher(policy, max_batch=8, max_delay_s=30.0, expected=lambda: 1, inline_lone_steps=False)
    with pytest.raises(RuntimeError, match="start"):
        batcher.step_now(state, images, proprio)

    async def go():
        return batcher.step_now(state, images, proprio)

    assert asyncio.run(_with_batcher(batcher, go)) is None


class FixedTimePolicy:
    """A stand-in model whose every step takes `step_s`, whatever the batch and the machine's load:
    these tests are about when the batcher closes a batch, not about the model's answers."""

    def __init__(self, step_s: float) -> None:
        self.step_s = step_s

    def step(self, states, images, proprio, explain=False):
        threading.Event().wait(self.step_s)
        n = len(states)
        return SimpleNamespace(actions=np.zeros((n, 7), np.float32), states=list(states),
                               language_tokens=np.ones(n, np.int64), explanations=None)


def _timed_batches(step_s: float, max_delay_s: float, pauses: list[float]) -> list[int]:
    """Batch sizes when one lone call runs first, then calls come after each pause in `pauses`."""
    sizes: list[int] = []
    batcher = DynamicBatcher(FixedTimePolicy(step_s), max_batch=16, max_delay_s=max_delay_s, expected=lambda: 16,
                             on_batch=lambda n, s: sizes.append(n))
    images, proprio = np.zeros((1, 8, 8, 3), np.uint8), np.zeros(8, np.float32)

    async def go():
        await batcher.submit("warm", images, proprio)  # a first step: the batcher learns how long one takes
        calls = []
        for i, pause in enumerate(pauses):
            await asyncio.sleep(pause)
            calls.append(asyncio.ensure_future(batcher.submit(f"episode-{i}", images, proprio)))
        await asyncio.gather(*calls)

    asyncio.run(_with_batcher(batcher, go))
    return sizes


def test_a_batch_stays_open_while_calls_keep_joining_and_closes_after_a_gap():
    """Calls 0.5 s apart join one batch with a 0.8 s gap limit, although the third comes 1.0 s after
    the first; one 2.0 s later starts a batch of its own. (On a CPU a backlog of calls is taken in one
    by one after each step: a batch cut a fixed time after its first call would leave most behind.)"""
    assert _timed_batches(step_s=3.0, max_delay_s=0.8, pauses=[0.0, 0.5, 0.5, 2.0]) == [1, 3, 1]


def test_a_batch_never_waits_longer_than_a_model_step_takes():
    """Calls keep joining 0.4 s apart (inside the 0.8 s gap), but a step takes 1.0 s: the batch that
    started with the first call closes then, and the later calls go to the next one."""
    assert _timed_batches(step_s=1.0, max_delay_s=0.8, pauses=[0.0, 0.4, 0.4, 0.4, 0.4]) == [1, 3, 2]
