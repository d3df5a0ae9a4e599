"""The two `grpc.aio` server interceptors: bearer-token authentication and safe request decoding.

`BearerTokenInterceptor`: every call must carry `authorization: Bearer <token>`, one of the server's
tokens, each naming a client (`--token` is the one anonymous client, `--tokens FILE` names several);
the health service is exempt so that container health checks and load balancers need no secret. Tokens
are compared in constant time, and a refused call's bytes are never parsed: gRPC hands them over raw.
The client's name is put in `current_client` for the service, which scopes episodes by it.

`RequestDecodingInterceptor`: gRPC would answer UNKNOWN (and log a traceback) for bytes that are no
valid request; instead the request arrives as an `InvalidArgument` (or `MessageTooLarge`) that the
service raises through its one error mapping, so the call is counted and gets the documented code.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable, Mapping
from contextvars import ContextVar

import grpc
from slotvla_client._proto import policy_pb2 as pb

from .errors import InvalidArgument, MessageTooLarge

_EXEMPT_PREFIXES = ("/grpc.health.v1.Health/",)
_SERVICE = pb.DESCRIPTOR.services_by_name["PolicyService"]
_SERVICE_PREFIX = f"/{_SERVICE.full_name}/"

# The client the call's token belongs to ("" without auth or with the single --token); set per call.
current_client: ContextVar[str] = ContextVar("slotvla_client", default="")


def _replace(handler: grpc.RpcMethodHandler, behavior=None, request_deserializer=...) -> grpc.RpcMethodHandler:
    """A handler of the same kind (unary or streaming) as `handler`, with its behavior or decoder swapped."""
    kwargs = {
        "request_deserializer": handler.request_deserializer if request_deserializer is ... else request_deserializer,
        "response_serializer": handler.response_serializer,
    }
    if handler.unary_unary:
        return grpc.unary_unary_rpc_method_handler(behavior or handler.unary_unary, **kwargs)
    if handler.unary_stream:
        return grpc.unary_stream_rpc_method_handler(behavior or handler.unary_stream, **kwargs)
    if handler.stream_unary:
        return grpc.stream_unary_rpc_method_handler(behavior or handler.stream_unary, **kwargs)
    return grpc.stream_stream_rpc_method_handler(behavior or handler.stream_stream, **kwargs)


def _streams_responses(handler: grpc.RpcMethodHandler) -> bool:
    return bool(handler.unary_stream or handler.stream_stream)


def _deny(handler: grpc.RpcMethodHandler, message: str) -> grpc.RpcMethodHandler:
    """A handler that only aborts UNAUTHENTICATED, and takes the request as raw bytes (never parsed)."""

    # `del` first: abort raises, and the traceback (kept in a reference cycle until the garbage
    # collector runs) would otherwise hold the frame and with it the request's bytes, up to
    # max_receive_message_length each (+40 to +60 MB of RSS over 2,000 refused 1.3 MB calls).
    async def abort_unary(request_or_iterator, context):
        del request_or_iterator
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

    async def abort_stream(request_or_iterator, context):
        del request_or_iterator
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, message)
        yield  # pragma: no cover  (makes this an async generator, as streaming responses need)

    return _replace(handler, abort_stream if _streams_responses(handler) else abort_unary, request_deserializer=None)


def _as_client(handler: grpc.RpcMethodHandler, client: str) -> grpc.RpcMethodHandler:
    """`handler` run with `current_client` set to `client` (each call runs in a task of its own)."""
    inner = handler.unary_unary or handler.unary_stream or handler.stream_unary or handler.stream_stream

    async def unary(request_or_iterator, context):
        current_client.set(client)
        return await inner(request_or_iterator, context)

    async def stream(request_or_iterator, context):
        current_client.set(client)
        async for response in inner(request_or_iterator, context):
            yield response

    return _replace(handler, stream if _streams_responses(handler) else unary)


class BearerTokenInterceptor(grpc.aio.ServerInterceptor):
    """Rejects calls without a known `authorization: Bearer <token>` (UNAUTHENTICATED); names the client."""

    def __init__(self, tokens: Mapping[str, str], on_reject: Callable[[str], None] | None = None) -> None:
        """`tokens` maps each token to its client's name; `on_reject(method)` is told of each refused call."""
        if not tokens or not all(tokens):
            raise ValueError("tokens is empty or holds an empty token, expected non-empty bearer tokens")
        self._clients = [(f"Bearer {token}".encode(), client) for token, client in tokens.items()]
        self._on_reject = on_reject

    def _client_of(self, sent: bytes) -> str | None:
        found = None
        for expected, client in self._clients:  # no early exit: the time taken says nothing about a token
            if hmac.compare_digest(sent, expected):
                found = client
        return found

    async def intercept_service(self, continuation, handler_call_details):
        handler = await continuation(handler_call_details)
        method = handler_call_details.method
        if handler is None or method.startswith(_EXEMPT_PREFIXES):
            return handler
        sent = b""
        for key, value in handler_call_details.invocation_metadata or ():
            if key == "authorization":
                sent = value.encode("latin-1", "replace") if isinstance(value, str) else value
                break
        client = self._client_of(sent)
        if client is not None:
            return _as_client(handler, client) if client else handler
        if self._on_reject is not None:
            self._on_reject(method)
        reason = "missing" if not sent else "wrong"
        return _deny(handler, f"authorization metadata is {reason}: expected 'Bearer <token>' with a server token")


def _safe_decoder(decode: Callable[[bytes], object], message, max_bytes: int) -> Callable[[bytes], object]:
    """`decode`, but bytes over `max_bytes` or bytes that do not parse come back as the error to raise;
    `message` is the request's protobuf descriptor."""

    def parse(data: bytes):
        if len(data) > max_bytes:  # never parsed: nothing of it outlives this call
            return MessageTooLarge(
                f"{message.name} is {len(data)} bytes, the server accepts at most {max_bytes} "
                f"(max_message_bytes); send PNG or JPEG images, or fewer cameras"
            )
        try:
            return decode(data)
        except Exception:  # DecodeError, bad UTF-8 in a string field: the bytes are not this message
            return InvalidArgument(
                f"request is not a valid {message.full_name} "
                f"({len(data)} bytes that do not parse as one; send the message the proto defines)"
            )

    return parse


class RequestDecodingInterceptor(grpc.aio.ServerInterceptor):
    """PolicyService requests that are too large or do not parse arrive as the error the service raises."""

    def __init__(self, max_message_bytes: int) -> None:
        self.max_message_bytes = max_message_bytes

    async def intercept_service(self, continuation, handler_call_details):
        handler = await continuation(handler_call_details)
        method = handler_call_details.method
        if handler is None or not method.startswith(_SERVICE_PREFIX) or handler.request_deserializer is None:
            return handler
        rpc = _SERVICE.methods_by_name.get(method[len(_SERVICE_PREFIX) :])
        if rpc is None:
            return handler
        decode = _safe_decoder(handler.request_deserializer, rpc.input_type, self.max_message_bytes)
        return _replace(handler, request_deserializer=decode)
