"""Python client of the SlotVLA policy server: grpcio, protobuf and numpy, no torch, no simulator.

from slotvla_client import PolicyClient
client = PolicyClient("localhost:50051", timeout_s=10.0)
with client.start_episode("put the bowl on the plate", seed=0) as ep:
    r = ep.act({"agentview": rgb_uint8_hxwx3}, proprio_float32)
    r.values  # (7,) float32 in env units
"""

from .client import Episode, PolicyClient
from .errors import PolicyError
from .images import encode_image, encode_observation
from .results import ActResult, Explanation
from .routing import EPISODE_KEY
from .streamed import StreamedEpisode
from .transport import Transport

__all__ = [
    "EPISODE_KEY",
    "ActResult",
    "Episode",
    "Explanation",
    "PolicyClient",
    "PolicyError",
    "StreamedEpisode",
    "Transport",
    "encode_image",
    "encode_observation",
]
