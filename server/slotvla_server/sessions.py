"""Live episodes: per-episode state, the step counter, the last answer, the owner and the idle TTL.

Episodes are kept per client (the name its token maps to, "" for the anonymous one): an id names an
episode only within its client, so another client's lookup of it is NOT_FOUND, exactly as for an id
that never existed, and a client can neither act on, end, nor learn of another's episodes. The TTL
is checked at every lookup; `sweep` only frees the memory of episodes nobody asks for.

A `Session` holds the policy's immutable `EpisodeState` (encoded instruction, carried slots) and is
replaced, not mutated, by each answered step, so a retry can be answered from `last_response` without
touching the slots. The store is used from the event loop thread only, so it needs no locks.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .errors import EpisodeBusy, EpisodeExists, EpisodeLimit, EpisodeNotFound, shown


@dataclass(eq=False)
class Session:
    """One live episode. `state` is None while StartEpisode is still encoding the instruction."""

    episode_id: str
    instruction: str
    seed: int
    created: float  # clock() seconds
    last_seen: float  # clock() seconds of the last call that named this episode
    state: Any = None  # slotvla.policy.EpisodeState after the start, replaced by every answered step
    step: int = 0  # the next step expected (= steps answered so far)
    last_response: Any = None  # pb.ActResponse of step - 1, answered again on a retry
    last_act: float | None = None  # clock() seconds when the last Act arrived or was answered
    in_flight: int | None = None  # the step being computed right now, if any
    ended: bool = False
    extra_bytes: int = field(default=0)  # size of last_response, kept for the memory gauge
    client: str = ""  # who started it (the token's client name); only that client can see it

    @property
    def ready(self) -> bool:
        """The instruction is encoded and Act may be called."""
        return self.state is not None

    def nbytes(self) -> int:
        """Memory this episode holds beyond its Python objects: tensors plus the cached answer."""
        return (self.state.nbytes() if self.state is not None else 0) + self.extra_bytes


class SessionStore:
    """Episodes by id, with a limit on how many live at once and an idle TTL."""

    def __init__(self, max_episodes: int, idle_ttl_s: float, clock: Callable[[], float] = time.monotonic):
        """`clock` is monotonic seconds; tests of the TTL may pass their own."""
        if max_episodes < 1:
            raise ValueError(f"max_episodes is {max_episodes}, expected >= 1")
        if idle_ttl_s <= 0:
            raise ValueError(f"idle_ttl_s is {idle_ttl_s}, expected > 0")
        self.max_episodes = max_episodes
        self.idle_ttl_s = idle_ttl_s
        self.clock = clock
        self._sessions: dict[tuple[str, str], Session] = {}  # by (client, episode_id)

    def __len__(self) -> int:
        return len(self._sessions)

    def __contains__(self, episode_id: str) -> bool:
        return self.has(episode_id)

    def has(self, episode_id: str, client: str = "") -> bool:
        """The client has a live episode of this id (expired ones are not)."""
        return self._live(episode_id, client) is not None

    def _expired(self, s: Session) -> bool:
        return s.ready and s.in_flight is None and self.clock() - s.last_seen > self.idle_ttl_s

    def _live(self, episode_id: str, client: str) -> Session | None:
        """The session, unless it has been idle past the TTL (then it is ended here, whatever the sweep)."""
        session = self._sessions.get((client, episode_id))
        if session is not None and self._expired(session):
            self._drop(session)
            return None
        return session

    def _drop(self, session: Session) -> None:
        key = (session.client, session.episode_id)
        if self._sessions.get(key) is session:
            del self._sessions[key]
        session.ended = True

    def reserve(self, episode_id: str, instruction: str, seed: int, client: str = "") -> tuple[Session, bool]:
        """Take a place for a new episode -> (session, created). A same-id retry gets the existing one."""
        existing = self._live(episode_id, client)
        if existing is not None:
            if existing.instruction == instruction and existing.seed == seed and existing.step == 0:
                if not existing.ready:
                    raise EpisodeBusy(f"episode {episode_id!r} is still starting; retry in a moment")
                existing.last_seen = self.clock()
                return existing, False
            raise EpisodeExists(
                f"episode_id {episode_id!r} is taken by a live episode with a different instruction, seed or step"
            )
        if len(self._sessions) >= self.max_episodes:
            raise EpisodeLimit(
                f"the server holds its maximum of {self.max_episodes} live episodes; end one (EndEpisode) "
                f"or wait for idle ones to expire after {self.idle_ttl_s:g} s"
            )
        now = self.clock()
        session = Session(
            episode_id=episode_id, instruction=instruction, seed=seed, created=now, last_seen=now, client=client
        )
        self._sessions[(client, episode_id)] = session
        return session, True

    def release(self, session: Session) -> None:
        """Give back a place whose start failed."""
        self._drop(session)

    def get(self, episode_id: str, client: str = "") -> Session:
        """The client's live, started episode with this id (and mark it seen), else EpisodeNotFound."""
        session = self._live(episode_id, client)
        if session is None or not session.ready:
            raise EpisodeNotFound(
                f"episode_id {shown(episode_id)} is not a live episode (never started, ended, or idle for more "
                f"than {self.idle_ttl_s:g} s)"
            )
        session.last_seen = self.clock()
        return session

    def end(self, episode_id: str, client: str = "") -> Session:
        """Remove an episode; an Act in flight for it finishes but its answer is not kept."""
        session = self.get(episode_id, client)
        self._drop(session)
        return session

    def sweep(self) -> list[Session]:
        """Free every episode idle for longer than the TTL (never one with an Act in flight). Lookups
        already treat those as gone; this only gives their memory back."""
        expired = [s for s in self._sessions.values() if self._expired(s)]
        for s in expired:
            self._drop(s)
        return expired

    def active(self, window_s: float) -> int:
        """Episodes with an Act in flight, or one that arrived or was answered in the last `window_s` s."""
        since = self.clock() - window_s
        return sum(
            1
            for s in self._sessions.values()
            if s.in_flight is not None or (s.last_act is not None and s.last_act >= since)
        )

    def nbytes(self) -> int:
        """Memory held by all live episodes' tensors and cached answers."""
        return sum(s.nbytes() for s in self._sessions.values())
