"""`PolicyError`: every failed call, with the gRPC status code and the server's message."""

from __future__ import annotations

import grpc


class PolicyError(grpc.RpcError):
    """A call failed: `.code` is a `grpc.StatusCode`, `.details` the server's message (names the field).

    It subclasses `grpc.RpcError`, so `except grpc.RpcError` also catches it; unlike a raw RpcError,
    `code` and `details` are attributes, not methods.
    """

    def __init__(self, code: grpc.StatusCode, details: str) -> None:
        super().__init__(f"{code.name}: {details}")
        self.code = code
        self.details = details

    @staticmethod
    def status_of(exc: grpc.RpcError) -> tuple[grpc.StatusCode, str]:
        """(code, details) of a raw RpcError from a call (UNKNOWN and its text for one that lacks them)."""
        code = exc.code() if callable(getattr(exc, "code", None)) else grpc.StatusCode.UNKNOWN
        details = exc.details() if callable(getattr(exc, "details", None)) else str(exc)
        return code, details or ""

    def __reduce__(self):  # keeps it picklable for multiprocessing result queues (no custom state)
        return (type(self), (self.code, self.details))
