"""`decode_observation` on its own: proprio held to its physical range in the float32 the model gets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from slotvla_client._proto import policy_pb2 as pb
from slotvla_server.errors import InvalidArgument
from slotvla_server.observations import ObservationSpec, decode_observation

SPEC = ObservationSpec(("agentview",), 8, 2, ((-math.pi, math.pi), (0.0, 0.04)))


def _obs(proprio) -> pb.Observation:
    image = pb.Image(camera="agentview", height=8, width=8, encoding=pb.Image.RAW_RGB8, data=bytes(8 * 8 * 3))
    return pb.Observation(images=[image], proprio=proprio)


def test_a_bound_sent_as_float32_is_inside_its_range():
    # float32(pi) is 3.1415927 > math.pi: a client that wraps angles in float32 sends it
    images, proprio = decode_observation(_obs([float(np.float32(np.pi)), 0.04]), SPEC)
    assert images.shape == (1, 8, 8, 3) and images.flags.writeable
    assert proprio.dtype == np.float32 and proprio[0] == np.float32(np.pi)


def test_a_value_past_its_bound_names_the_entry():
    with pytest.raises(InvalidArgument, match=r"observation.proprio\[0\] is 3.1416, expected -3.14159 to 3.14159"):
        decode_observation(_obs([3.1416, 0.0]), SPEC)
    with pytest.raises(InvalidArgument, match=r"non-finite values \(NaN or inf\) at index \[1\]"):
        decode_observation(_obs([0.0, math.inf]), SPEC)
    with pytest.raises(InvalidArgument, match="has 1 values, the model expects 2"):
        decode_observation(_obs([0.0]), SPEC)
