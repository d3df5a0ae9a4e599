"""Generated gRPC stubs of proto/slotvla/v1/policy.proto (by client/generate_stubs.py; do not edit)."""

from . import policy_pb2, policy_pb2_grpc

__all__ = ["policy_pb2", "policy_pb2_grpc"]
