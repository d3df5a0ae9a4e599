"""The metadata key that keeps an episode on one replica behind a load balancer.

Every call of an episode (`StartEpisode`, each `Act`, `StreamEpisode`, `EndEpisode`) carries
`slotvla-episode: <episode id>`. The id is chosen by the client before `StartEpisode`, so a balancer
that hashes on this header (deploy/balancer/nginx.conf: `hash $http_slotvla_episode consistent`)
sends the episode's first call where all its later ones go: the replica that holds its slots.
"""

from __future__ import annotations

EPISODE_KEY = "slotvla-episode"


def with_episode(metadata: tuple[tuple[str, str], ...], episode_id: str) -> tuple[tuple[str, str], ...]:
    """`metadata` plus the episode key for `episode_id`."""
    return (*metadata, (EPISODE_KEY, episode_id))
