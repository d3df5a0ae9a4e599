"""What `Episode.act` returns: the action as numpy, token counts, timings and an optional explanation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._proto import policy_pb2 as pb


@dataclass(frozen=True)
class Explanation:
    """The model's object slots at one step (see the proto's `Explanation`)."""

    boxes: np.ndarray  # (N_slots, 4) float32 cx, cy, w, h in [0, 1] of the upright image
    objectness: np.ndarray  # (N_slots,) float32 in [0, 1]
    relevance: np.ndarray  # (N_slots,) float32 in [0, 1]
    kept: np.ndarray  # (N_S,) int64 indices of the slots passed to the decoder

    @classmethod
    def from_proto(cls, msg: pb.Explanation) -> Explanation:
        """Unpack the packed repeated fields into arrays."""
        return cls(
            boxes=np.asarray(msg.boxes, dtype=np.float32).reshape(-1, 4),
            objectness=np.asarray(msg.objectness, dtype=np.float32),
            relevance=np.asarray(msg.relevance, dtype=np.float32),
            kept=np.asarray(msg.kept, dtype=np.int64),
        )


@dataclass(frozen=True)
class ActResult:
    """One step's answer as the client sees it."""

    step: int  # the step this answers (0-based)
    values: np.ndarray  # (action_dim,) float32 in env units
    tokens: dict[str, int]  # object, relation, dense, language, total
    queue_ms: float  # waited in the server's batcher
    inference_ms: float  # the model step this call was batched into
    batch_size: int  # episodes in that model step
    round_trip_ms: float  # measured by the client, including retries
    replayed: bool  # the server's cached answer to a retried step
    explanation: Explanation | None

    @classmethod
    def from_proto(cls, msg: pb.ActResponse, round_trip_ms: float) -> ActResult:
        """Build from an `ActResponse` and the client's own wall-clock measurement."""
        action = msg.action
        tok = action.tokens
        return cls(
            step=int(msg.step),
            values=np.asarray(action.values, dtype=np.float32),
            tokens={
                "object": tok.object,
                "relation": tok.relation,
                "dense": tok.dense,
                "language": tok.language,
                "total": tok.total,
            },
            queue_ms=float(action.timing.queue_ms),
            inference_ms=float(action.timing.inference_ms),
            batch_size=int(action.timing.batch_size),
            round_trip_ms=float(round_trip_ms),
            replayed=bool(msg.replayed),
            explanation=Explanation.from_proto(action.explanation) if action.HasField("explanation") else None,
        )
