"""The policy server over real gRPC on loopback, with a real tiny SlotVLA checkpoint (no mocks).

Covers the episode semantics: slot carryover, isolation between episodes in shared batches,
exactly-once steps, step order, NOT_FOUND, the episode limit, the idle TTL, StreamEpisode, health and
reflection.
"""

from __future__ import annotations

import time

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from slotvla_client import PolicyClient, PolicyError
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client._proto import policy_pb2_grpc as pb_grpc
from slotvla_client.images import encode_observation
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

INSTRUCTION = "put the black bowl on the plate"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from slotvla.cli import main

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def policy(checkpoint):
    from slotvla.policy import SlotVLAPolicy

    return SlotVLAPolicy.from_checkpoint(checkpoint)


def _settings(**kw) -> ServerSettings:
    base = {"host": "127.0.0.1", "port": 0, "metrics_port": -1, "max_batch": 8, "max_delay_ms": 5.0}
    base.update(kw)
    return ServerSettings(**base)


@pytest.fixture(scope="module")
def server(policy):
    with ServerThread(policy, _settings()) as srv:
        yield srv


@pytest.fixture(scope="module")
def client(server):
    with PolicyClient(server.target, timeout_s=30.0) as c:
        yield c


@pytest.fixture(scope="module")
def stub(server):
    channel = grpc.insecure_channel(server.target)
    yield pb_grpc.PolicyServiceStub(channel)
    channel.close()


def frames(policy, n: int, seed: int):
    """n observations ({camera: (H, W, 3) uint8}, (proprio_dim,) float32) of random pixels."""
    rng = np.random.default_rng(seed)
    spec = policy.spec
    return [
        (
            {c: rng.integers(0, 256, (spec.image_size, spec.image_size, 3), dtype=np.uint8) for c in spec.cameras},
            rng.normal(0, 0.1, spec.proprio_dim).astype(np.float32),
        )
        for _ in range(n)
    ]


def run_alone(client, obs, seed: int, explain: bool = False):
    with client.start_episode(INSTRUCTION, seed=seed) as ep:
        return [ep.act(img, prop, explain=explain) for img, prop in obs]


def test_model_info_describes_the_policy(client, policy):
    info = client.model_info()
    spec = policy.spec
    assert (info.variant, info.preset) == (spec.variant, spec.preset)
    assert tuple(info.cameras) == tuple(spec.cameras)
    assert info.image_size == spec.image_size and info.proprio_dim == spec.proprio_dim
    assert info.visual_tokens_per_step == spec.visual_tokens_per_step
    assert info.gflops_per_step == pytest.approx(spec.gflops_per_step)
    assert info.checkpoint_digest.startswith("sha256:") and info.max_batch == 8
    assert (info.slots, info.slot_filter, info.slot_carryover) == (24, True, True)  # the tiny preset's


def test_actions_match_the_policy_in_process(client, policy):
    obs = frames(policy, 3, seed=1)
    served = run_alone(client, obs, seed=7)
    state = policy.new_episode(INSTRUCTION, 7)
    for (img, prop), r in zip(obs, served, strict=True):
        images = np.stack([img[c] for c in policy.spec.cameras])[None]
        result = policy.step([state], images, prop[None])
        state = result.states[0]
        np.testing.assert_allclose(r.values, result.actions[0], atol=1e-5)
        assert r.values.shape == (7,) and r.values.dtype == np.float32
    assert served[0].tokens["object"] + served[0].tokens["relation"] + served[0].tokens["dense"] == (
        policy.spec.visual_tokens_per_step
    )
    assert served[0].tokens["total"] == policy.spec.visual_tokens_per_step + served[0].tokens["language"]


def test_slots_carry_over_between_steps(client, policy):
    """Step 1 of an episode differs from step 0 of a fresh one on the same frame: the slots carried."""
    a, b = frames(policy, 2, seed=2)
    carried = run_alone(client, [a, b], seed=3, explain=True)[1]
    fresh = run_alone(client, [b], seed=3, explain=True)[0]
    assert carried.explanation is not None and fresh.explanation is not None
    assert not np.allclose(carried.explanation.boxes, fresh.explanation.boxes, atol=1e-4)


def test_interleaved_episodes_do_not_leak(client, policy):
    """Two episodes fed the same frames, interleaved step by step, act as each does alone."""
    obs = frames(policy, 4, seed=4)
    alone_a = run_alone(client, obs, seed=11)
    alone_b = run_alone(client, obs, seed=12)
    with client.start_episode(INSTRUCTION, seed=11) as ea, client.start_episode(INSTRUCTION, seed=12) as eb:
        for k, (img, prop) in enumerate(obs):
            ra, rb = ea.act(img, prop), eb.act(img, prop)
            np.testing.assert_allclose(ra.values, alone_a[k].values, atol=1e-5)
            np.testing.assert_allclose(rb.values, alone_b[k].values, atol=1e-5)


def test_episodes_at_different_steps_share_a_batch(policy):
    """With a long max_delay, concurrent Acts of two episodes at steps 0 and 2 form one batch whose
    answers equal each episode stepped alone."""
    obs = frames(policy, 3, seed=5)
    with ServerThread(policy, _settings(max_delay_ms=3000.0)) as srv, PolicyClient(srv.target, timeout_s=60) as c:
        alone_a = run_alone(c, obs, seed=21)
        alone_b = run_alone(c, obs[:1], seed=22)
        ea = c.start_episode(INSTRUCTION, seed=21)
        eb = c.start_episode(INSTRUCTION, seed=22)
        ea.act(*obs[0])
        ea.act(*obs[1])
        # B first: its batch waits for A, which was just answered and so is expected soon
        fb = c.transport.stub.Act.future(
            pb.ActRequest(episode_id=eb.episode_id, step=0, observation=encode_observation(*obs[0]))
        )
        fa = c.transport.stub.Act.future(
            pb.ActRequest(episode_id=ea.episode_id, step=2, observation=encode_observation(*obs[2]))
        )
        ra, rb = fa.result(timeout=60), fb.result(timeout=60)
        assert ra.action.timing.batch_size == 2 and rb.action.timing.batch_size == 2
        np.testing.assert_allclose(ra.action.values, alone_a[2].values, atol=1e-5)
        np.testing.assert_allclose(rb.action.values, alone_b[0].values, atol=1e-5)


def test_second_act_in_flight_is_failed_precondition(policy):
    obs = frames(policy, 2, seed=6)
    with ServerThread(policy, _settings(max_delay_ms=3000.0)) as srv, PolicyClient(srv.target, timeout_s=60) as c:
        ea = c.start_episode(INSTRUCTION, seed=1)
        eb = c.start_episode(INSTRUCTION, seed=2)
        ea.act(*obs[0])  # A was just answered: B's next Act waits for A (up to 3 s)
        request = pb.ActRequest(episode_id=eb.episode_id, step=0, observation=encode_observation(*obs[1]))
        first = c.transport.stub.Act.future(request)
        time.sleep(0.3)  # let the first reach the batcher
        with pytest.raises(grpc.RpcError) as err:
            c.transport.stub.Act(request, timeout=30)
        assert err.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "in flight" in err.value.details()
        assert first.result(timeout=60).step == 0


def test_retried_step_returns_the_cached_answer_and_does_not_advance(client, stub, policy):
    obs = frames(policy, 3, seed=7)
    reference = run_alone(client, obs, seed=31)
    with client.start_episode(INSTRUCTION, seed=31) as ep:
        first = [ep.act(*obs[0]), ep.act(*obs[1])]
        retry = stub.Act(pb.ActRequest(episode_id=ep.episode_id, step=1, observation=encode_observation(*obs[1])))
        assert retry.replayed and retry.step == 1
        assert list(retry.action.values) == first[1].values.tolist()
        assert retry.action.timing.inference_ms == first[1].inference_ms  # the very same answer
        # the retry did not advance the slots: step 2 is what an un-retried episode gives
        np.testing.assert_allclose(ep.act(*obs[2]).values, reference[2].values, atol=1e-5)


@pytest.mark.parametrize("step", [0, 5])
def test_older_or_skipped_step_is_failed_precondition(client, policy, step):
    obs = frames(policy, 3, seed=8)
    with client.start_episode(INSTRUCTION, seed=1) as ep:
        ep.act(*obs[0])
        ep.act(*obs[1])
        ep.act(*obs[2])  # answered 0, 1, 2: 2 is a retry, 3 is next
        ep.step = step
        with pytest.raises(PolicyError) as err:
            ep.act(*obs[0])
        assert err.value.code == grpc.StatusCode.FAILED_PRECONDITION
        assert f"step is {step}" in err.value.details and "expects step 3" in err.value.details


def test_unknown_episode_is_not_found(stub, policy):
    obs = frames(policy, 1, seed=9)[0]
    with pytest.raises(grpc.RpcError) as err:
        stub.Act(pb.ActRequest(episode_id="no-such-episode", step=0, observation=encode_observation(*obs)))
    assert err.value.code() == grpc.StatusCode.NOT_FOUND
    assert "no-such-episode" in err.value.details()
    with pytest.raises(grpc.RpcError) as err:
        stub.EndEpisode(pb.EndEpisodeRequest(episode_id="no-such-episode"))
    assert err.value.code() == grpc.StatusCode.NOT_FOUND


def test_ended_episode_is_not_found(client, policy):
    obs = frames(policy, 1, seed=10)[0]
    ep = client.start_episode(INSTRUCTION)
    ep.act(*obs)
    assert ep.end() == 1
    ep.ended = False  # pretend the client forgot, to see what the server says
    with pytest.raises(PolicyError) as err:
        ep.act(*obs)
    assert err.value.code == grpc.StatusCode.NOT_FOUND


def test_episode_limit_and_idle_ttl(policy):
    obs = frames(policy, 1, seed=11)[0]
    settings = _settings(max_episodes=2, idle_ttl_s=2.0, sweep_interval_s=0.1)
    with ServerThread(policy, settings) as srv, PolicyClient(srv.target, timeout_s=30) as c:
        a = c.start_episode(INSTRUCTION)
        b = c.start_episode(INSTRUCTION)
        with pytest.raises(PolicyError) as err:
            c.start_episode(INSTRUCTION)
        assert err.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "maximum of 2 live episodes" in err.value.details
        a.end()  # frees its place
        c.start_episode(INSTRUCTION).act(*obs)
        # idle episodes expire: the sweeper ends them after the TTL, and then they are NOT_FOUND
        deadline = time.monotonic() + 60
        while len(srv.server.store) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(srv.server.store) == 0
        assert srv.server.metrics.evictions._value.get() == 2
        with pytest.raises(PolicyError) as err:
            b.act(*obs)
        assert err.value.code == grpc.StatusCode.NOT_FOUND


def test_start_episode_is_idempotent_for_a_named_episode(stub):
    request = pb.StartEpisodeRequest(instruction=INSTRUCTION, episode_id="ep-idem-1", seed=5)
    first = stub.StartEpisode(request)
    again = stub.StartEpisode(request)
    assert first.episode_id == again.episode_id == "ep-idem-1" and again.seed == 5
    with pytest.raises(grpc.RpcError) as err:
        stub.StartEpisode(pb.StartEpisodeRequest(instruction="open the drawer", episode_id="ep-idem-1", seed=5))
    assert err.value.code() == grpc.StatusCode.ALREADY_EXISTS
    stub.EndEpisode(pb.EndEpisodeRequest(episode_id="ep-idem-1"))


def test_stream_episode_acts_like_unary_and_ends_on_close(client, stub, policy):
    obs = frames(policy, 3, seed=12)
    reference = run_alone(client, obs, seed=41)
    started = stub.StartEpisode(pb.StartEpisodeRequest(instruction=INSTRUCTION, seed=41))
    requests = [
        pb.ActRequest(episode_id=started.episode_id if k == 0 else "", step=k, observation=encode_observation(*o))
        for k, o in enumerate(obs)
    ]
    answers = list(stub.StreamEpisode(iter(requests), timeout=60))
    assert [a.step for a in answers] == [0, 1, 2]
    for a, r in zip(answers, reference, strict=True):
        np.testing.assert_allclose(a.action.values, r.values, atol=1e-5)
    with pytest.raises(grpc.RpcError) as err:  # the stream owned the episode
        stub.EndEpisode(pb.EndEpisodeRequest(episode_id=started.episode_id))
    assert err.value.code() == grpc.StatusCode.NOT_FOUND


def test_a_streamed_episode_carries_its_slots_like_a_unary_one_and_ends_with_its_stream(client, stub, policy):
    obs = frames(policy, 4, seed=14)
    reference = run_alone(client, obs, seed=43)
    with client.stream_episode(INSTRUCTION, seed=43) as ep:
        got = [ep.act(img, prop) for img, prop in obs]
    assert [r.step for r in got] == [0, 1, 2, 3] and ep.end() == 4
    for g, r in zip(got, reference, strict=True):
        np.testing.assert_allclose(g.values, r.values, atol=1e-5)
        assert g.round_trip_ms > 0 and g.batch_size == 1
    # end() returned after the server's status: the episode is gone there already
    with pytest.raises(grpc.RpcError) as err:
        stub.EndEpisode(pb.EndEpisodeRequest(episode_id=ep.episode_id))
    assert err.value.code() == grpc.StatusCode.NOT_FOUND
    with pytest.raises(PolicyError, match="was ended") as ended:
        ep.act(*obs[0])
    assert ended.value.code == grpc.StatusCode.FAILED_PRECONDITION


def test_a_refused_streamed_step_names_the_field_and_ends_the_episode(client, stub, policy):
    img, prop = frames(policy, 1, seed=15)[0]
    ep = client.stream_episode(INSTRUCTION, seed=44)
    ep.act(img, prop)
    with pytest.raises(PolicyError, match=r"observation.proprio has .* values.*episode .* ended") as err:
        ep.act(img, np.zeros(len(prop) + 1, np.float32))
    assert err.value.code == grpc.StatusCode.INVALID_ARGUMENT and ep.ended
    with pytest.raises(grpc.RpcError) as gone:
        stub.EndEpisode(pb.EndEpisodeRequest(episode_id=ep.episode_id))
    assert gone.value.code() == grpc.StatusCode.NOT_FOUND
    with pytest.raises(PolicyError, match="was ended") as after:
        ep.act(img, prop)
    assert after.value.code == grpc.StatusCode.FAILED_PRECONDITION
    # the server goes on serving others
    with client.stream_episode(INSTRUCTION, seed=45) as other:
        assert other.act(img, prop).step == 0


def test_a_streamed_episode_ended_before_its_first_step_is_ended_on_the_server(client, stub):
    # a stream names its episode only with its first step; with none, end() must end it by name
    ep = client.stream_episode(INSTRUCTION, seed=46)
    assert ep.end() == 0
    with pytest.raises(grpc.RpcError) as gone:
        stub.EndEpisode(pb.EndEpisodeRequest(episode_id=ep.episode_id))
    assert gone.value.code() == grpc.StatusCode.NOT_FOUND


def test_a_stream_needs_a_positive_deadline(client):
    with pytest.raises(ValueError, match="deadline_s is 0"):
        client.stream_episode(INSTRUCTION, deadline_s=0)


def test_stream_rejects_a_second_episode(stub, policy):
    obs = frames(policy, 1, seed=13)[0]
    a = stub.StartEpisode(pb.StartEpisodeRequest(instruction=INSTRUCTION))
    b = stub.StartEpisode(pb.StartEpisodeRequest(instruction=INSTRUCTION))
    requests = [
        pb.ActRequest(episode_id=a.episode_id, step=0, observation=encode_observation(*obs)),
        pb.ActRequest(episode_id=b.episode_id, step=0, observation=encode_observation(*obs)),
    ]
    with pytest.raises(grpc.RpcError) as err:
        list(stub.StreamEpisode(iter(requests), timeout=60))
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "this stream carries episode" in err.value.details()
    stub.EndEpisode(pb.EndEpisodeRequest(episode_id=b.episode_id))


def test_png_is_lossless_and_jpeg_is_accepted(client, policy):
    pytest.importorskip("PIL")
    obs = frames(policy, 1, seed=14)
    raw = run_alone(client, obs, seed=51)[0]
    with client.start_episode(INSTRUCTION, seed=51) as ep:
        png = ep.act(*obs[0], encoding="png")
    np.testing.assert_allclose(png.values, raw.values, atol=1e-5)
    with client.start_episode(INSTRUCTION, seed=51) as ep:
        jpeg = ep.act(*obs[0], encoding="jpeg")
    assert jpeg.values.shape == (7,) and np.isfinite(jpeg.values).all()


def test_health_is_serving_and_reflection_lists_the_service(server):
    channel = grpc.insecure_channel(server.target)
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", "slotvla.v1.PolicyService"):
        status = health.Check(health_pb2.HealthCheckRequest(service=service), timeout=10).status
        assert status == health_pb2.HealthCheckResponse.SERVING
    refl = reflection_pb2_grpc.ServerReflectionStub(channel)
    answers = list(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")])))
    names = {s.name for s in answers[0].list_services_response.service}
    assert {"slotvla.v1.PolicyService", "grpc.health.v1.Health"} <= names
    channel.close()


def test_healthcheck_command_against_a_live_server(server):
    from slotvla_server.healthcheck import main

    assert main(["--target", server.target]) == 0
    assert main(["--target", "127.0.0.1:1", "--timeout-s", "0.5"]) == 1


def test_the_warm_up_times_one_thread_against_every_core_and_plans_each_batch_size(server):
    """Without --torch-threads the server steps each batch size with the thread count it found faster."""
    from slotvla_server.torch_threads import usable_cores

    plan = server.server.batcher.thread_plan
    cores = usable_cores()
    if cores == 1:
        assert (plan.lone, plan.batch) == (1, 1) and not plan.measured_ms
        return
    assert set(plan.measured_ms) == {"b1t1", f"b1t{cores}", "b8t1", f"b8t{cores}"}  # max_batch 8 here
    assert plan.lone in (1, cores) and plan.batch in (1, cores)
    faster_alone = plan.measured_ms[f"b1t{cores}"] <= 0.9 * plan.measured_ms["b1t1"]
    assert plan.lone == (cores if faster_alone else 1)
