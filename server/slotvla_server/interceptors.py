"""Bearer-token authentication as a `grpc.aio` server interceptor.

Every call must carry `authorization: Bearer <token>`; the health service is exempt so that container
health checks and load balancers need no secret. The token is compared in constant time.
"""

from __future__ import annotations

import hmac

import grpc

_EXEMPT_PREFIXES = ("/grpc.health.v1.Health/",)


def _deny(handler: grpc.RpcMethodHandler, message: str) -> grpc.RpcMethodHandler:
    """A handler of the same kind (unary or streaming) as `handler` that only aborts UNAUTHENTICATED."""

    async def abort_unary(request_or_iterator, context):
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

    async def abort_stream(request_or_iterator, context):
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, message)
        yield  # pragma: no cover  (makes this an async generator, as streaming responses need)

    kwargs = {
        "request_deserializer": handler.request_deserializer,
        "response_serializer": handler.response_serializer,
    }
    if handler.unary_unary:
        return grpc.unary_unary_rpc_method_handler(abort_unary, **kwargs)
    if handler.unary_stream:
        return grpc.unary_stream_rpc_method_handler(abort_stream, **kwargs)
    if handler.stream_unary:
        return grpc.stream_unary_rpc_method_handler(abort_unary, **kwargs)
    return grpc.stream_stream_rpc_method_handler(abort_stream, **kwargs)


class BearerTokenInterceptor(grpc.aio.ServerInterceptor):
    """Rejects calls without the right `authorization: Bearer <token>` metadata (UNAUTHENTICATED)."""

    def __init__(self, token: str, on_reject=None) -> None:
        """`on_reject(method)` is told of each rejected call (for the error counter)."""
        if not token:
            raise ValueError("token is empty, expected a non-empty bearer token (or no interceptor)")
        self._expected = f"Bearer {token}".encode()
        self._on_reject = on_reject

    async def intercept_service(self, continuation, handler_call_details):
        handler = await continuation(handler_call_details)
        method = handler_call_details.method
        if handler is None or method.startswith(_EXEMPT_PREFIXES):
            return handler
        sent = ""
        for key, value in handler_call_details.invocation_metadata or ():
            if key == "authorization":
                sent = value if isinstance(value, str) else value.decode("latin-1")
                break
        if hmac.compare_digest(sent.encode(), self._expected):
            return handler
        if self._on_reject is not None:
            self._on_reject(method)
        reason = "missing" if not sent else "wrong"
        return _deny(handler, f"authorization metadata is {reason}: expected 'Bearer <token>' with the server's token")
