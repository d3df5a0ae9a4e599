"""The request an episode's step is sent as: `act_request` builds the `ActRequest` that `Act` and a
`StreamEpisode` call carry, its observation encoded by images.py."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ._proto import policy_pb2 as pb
from .images import encode_observation


def act_request(
    episode_id: str,
    step: int,
    images: Mapping[str, np.ndarray],
    proprio,
    explain: bool = False,
    encoding: str = "raw",
    jpeg_quality: int = 95,
) -> pb.ActRequest:
    """One step of an episode as sent by `Act` or on a `StreamEpisode` call."""
    return pb.ActRequest(
        episode_id=episode_id,
        step=step,
        observation=encode_observation(images, proprio, encoding, jpeg_quality),
        want_explanation=explain,
    )
