"""SessionStore: limits, idempotent starts, TTL sweeping, the activity count; states from a real policy."""

from __future__ import annotations

import pytest
from slotvla_server.errors import EpisodeBusy, EpisodeExists, EpisodeLimit, EpisodeNotFound
from slotvla_server.sessions import SessionStore


class Clock:
    """A clock the test moves by hand (the store takes any monotonic-seconds callable)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


def started(store: SessionStore, policy, episode_id: str, seed: int = 0):
    session, created = store.reserve(episode_id, "open the drawer", seed)
    assert created
    session.state = policy.new_episode("open the drawer", seed)
    return session


def test_limit_and_end_free_places(policy):
    store = SessionStore(max_episodes=2, idle_ttl_s=10, clock=Clock())
    started(store, policy, "a")
    started(store, policy, "b")
    with pytest.raises(EpisodeLimit, match="maximum of 2 live episodes"):
        store.reserve("c", "open the drawer", 0)
    store.end("a")
    started(store, policy, "c")
    assert len(store) == 2 and "a" not in store
    with pytest.raises(EpisodeNotFound, match="'a'"):
        store.get("a")


def test_same_id_retry_gets_the_same_episode_and_a_different_one_is_refused(policy):
    store = SessionStore(max_episodes=4, idle_ttl_s=10, clock=Clock())
    pending, created = store.reserve("a", "open the drawer", 3)
    with pytest.raises(EpisodeBusy, match="still starting"):
        store.reserve("a", "open the drawer", 3)
    with pytest.raises(EpisodeNotFound):  # not started yet: Act cannot find it
        store.get("a")
    pending.state = policy.new_episode("open the drawer", 3)
    again, created = store.reserve("a", "open the drawer", 3)
    assert again is pending and not created
    with pytest.raises(EpisodeExists):
        store.reserve("a", "open the drawer", 4)
    pending.step = 1  # once it has acted, even the same request is a different episode
    with pytest.raises(EpisodeExists):
        store.reserve("a", "open the drawer", 3)


def test_release_gives_back_a_failed_start(policy):
    store = SessionStore(max_episodes=1, idle_ttl_s=10, clock=Clock())
    session, _ = store.reserve("a", "open the drawer", 0)
    store.release(session)
    started(store, policy, "b")
    assert len(store) == 1


def test_sweep_ends_idle_episodes_but_not_busy_or_recent_ones(policy):
    clock = Clock()
    store = SessionStore(max_episodes=8, idle_ttl_s=5, clock=clock)
    idle, busy, _recent = (started(store, policy, name) for name in ("idle", "busy", "recent"))
    busy.in_flight = 0
    clock.now += 4
    store.get("recent")
    clock.now += 2  # idle and busy last seen 6 s ago, recent 2 s ago
    swept = store.sweep()
    assert [s.episode_id for s in swept] == ["idle"] and idle.ended
    assert "busy" in store and "recent" in store
    busy.in_flight = None
    clock.now += 10
    assert {s.episode_id for s in store.sweep()} == {"busy", "recent"}
    assert len(store) == 0


def test_active_counts_in_flight_and_recent_acts(policy):
    clock = Clock()
    store = SessionStore(max_episodes=8, idle_ttl_s=60, clock=clock)
    a, b, c = (started(store, policy, name) for name in "abc")
    assert store.active(1.0) == 0  # none has acted
    a.in_flight = 0
    b.last_act = clock.now - 0.5
    c.last_act = clock.now - 3.0
    assert store.active(1.0) == 2


def test_nbytes_adds_up_the_policy_states(policy):
    store = SessionStore(max_episodes=8, idle_ttl_s=60, clock=Clock())
    sessions = [started(store, policy, f"e{i}", seed=i) for i in range(3)]
    sessions[0].extra_bytes = 100
    assert store.nbytes() == sum(s.state.nbytes() for s in sessions) + 100 > 100


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="max_episodes"):
        SessionStore(max_episodes=0, idle_ttl_s=1)
    with pytest.raises(ValueError, match="idle_ttl_s"):
        SessionStore(max_episodes=1, idle_ttl_s=0)


def test_an_episode_idle_past_its_ttl_is_not_found_whatever_the_sweep(policy):
    clock = Clock()
    store = SessionStore(max_episodes=8, idle_ttl_s=3, clock=clock)
    started(store, policy, "idle")
    busy = started(store, policy, "busy")
    busy.in_flight = 0
    clock.now += 3.5  # no sweep has run
    with pytest.raises(EpisodeNotFound):
        store.get("idle")
    assert "idle" not in store and len(store) == 1
    assert store.get("busy") is busy  # a step in flight keeps it, as in the sweep
    session, created = store.reserve("idle", "open the drawer", 0)  # the id is free again
    assert created and not session.ready


def test_episodes_belong_to_their_client(policy):
    store = SessionStore(max_episodes=8, idle_ttl_s=10, clock=Clock())
    alice, created = store.reserve("ep-1", "open the drawer", 0, client="alice")
    alice.state = policy.new_episode("open the drawer", 0)
    with pytest.raises(EpisodeNotFound) as other:
        store.get("ep-1", client="bob")
    with pytest.raises(EpisodeNotFound) as never:
        store.get("ep-2", client="alice")
    assert str(other.value).replace("ep-1", "ep-2") == str(never.value)  # nothing tells the two apart
    with pytest.raises(EpisodeNotFound):
        store.end("ep-1", client="bob")
    bob, created = store.reserve("ep-1", "close the drawer", 1, client="bob")  # the same id, bob's own
    assert created and bob is not alice
    with pytest.raises(EpisodeExists):
        store.reserve("ep-1", "close the drawer", 1, client="alice")
    assert store.get("ep-1", client="alice") is alice and store.has("ep-1", client="bob")
