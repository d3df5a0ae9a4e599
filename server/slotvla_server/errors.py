"""The server's failures and the one function that maps any exception to a gRPC status.

Handlers raise these (or let `ValueError` from the policy through); `status_of` turns each into a
code and a message for the client. Anything unexpected becomes INTERNAL with a reference number, and
its traceback goes to the server log only.
"""

from __future__ import annotations

import itertools
import logging

import grpc

log = logging.getLogger("slotvla_server")


class ServingError(Exception):
    """A failure the client caused or must react to; `code` is the gRPC status it maps to."""

    code = grpc.StatusCode.INTERNAL


class InvalidArgument(ServingError):
    """A field has the wrong shape, encoding, size or value."""

    code = grpc.StatusCode.INVALID_ARGUMENT


class EpisodeNotFound(ServingError):
    """The episode id is unknown (to this client), was ended, or expired after the idle TTL."""

    code = grpc.StatusCode.NOT_FOUND


class EpisodeExists(ServingError):
    """StartEpisode named an id that a different episode of the same client already uses."""

    code = grpc.StatusCode.ALREADY_EXISTS


class StepOutOfOrder(ServingError):
    """Act for a step other than the next one (or a retry of the one just answered)."""

    code = grpc.StatusCode.FAILED_PRECONDITION


class EpisodeBusy(ServingError):
    """A second Act for an episode while one is in flight."""

    code = grpc.StatusCode.FAILED_PRECONDITION


class EpisodeLimit(ServingError):
    """The server holds as many live episodes as it may."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class MessageTooLarge(ServingError):
    """A request above the server's max_message_bytes."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class Unauthenticated(ServingError):
    """Missing or wrong bearer token."""

    code = grpc.StatusCode.UNAUTHENTICATED


class Draining(ServingError):
    """The server is shutting down and takes no new calls."""

    code = grpc.StatusCode.UNAVAILABLE


_incident = itertools.count(1)
# Status messages travel in trailing metadata, whose size gRPC limits (8 KB by default): a message
# that echoes a long value would turn the documented code into RESOURCE_EXHAUSTED on the client.
MAX_MESSAGE_CHARS = 512


def shown(value: str, limit: int = 64) -> str:
    """`value` quoted for an error message: whole when short, else its first `limit` characters and length."""
    if len(value) <= limit:
        return repr(value)
    return f"{value[:limit]!r}... ({len(value)} characters)"


def _cut(message: str) -> str:
    if len(message) <= MAX_MESSAGE_CHARS:
        return message
    return message[: MAX_MESSAGE_CHARS - 30] + f"... ({len(message)} characters in all)"


def status_of(exc: BaseException, method: str = "") -> tuple[grpc.StatusCode, str]:
    """(code, message) for the client, at most MAX_MESSAGE_CHARS long. ValueError (the policy's shape
    checks) is INVALID_ARGUMENT."""
    if isinstance(exc, ServingError):
        return exc.code, _cut(str(exc))
    if isinstance(exc, ValueError):
        return grpc.StatusCode.INVALID_ARGUMENT, _cut(str(exc))
    ref = next(_incident)
    log.error("internal error #%d in %s", ref, method or "a call", exc_info=exc)
    return grpc.StatusCode.INTERNAL, f"internal server error #{ref} (details are in the server log)"
