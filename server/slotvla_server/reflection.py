"""Server reflection under both names tools ask for: `grpc.reflection.v1` and `grpc.reflection.v1alpha`.

grpcio-reflection (1.85, the newest) implements only v1alpha, and tools that ask only for v1 get
UNIMPLEMENTED from it (grpc-java has deprecated v1alpha). v1 is the same protocol
renamed: its messages have the same fields under the same numbers, so the one v1alpha servicer
answers v1 calls byte for byte once it is registered under the v1 method name as well.
"""

from __future__ import annotations

import grpc
from google.protobuf import descriptor_pb2, descriptor_pool, text_format
from grpc_reflection.v1alpha import reflection, reflection_pb2, reflection_pb2_grpc

V1ALPHA_SERVICE_NAME = reflection.SERVICE_NAME  # "grpc.reflection.v1alpha.ServerReflection"
V1_SERVICE_NAME = "grpc.reflection.v1.ServerReflection"
_V1_FILE = "grpc/reflection/v1/reflection.proto"


def _describe_v1(pool: descriptor_pool.DescriptorPool) -> None:
    """Put v1's file (v1alpha's, renamed) into `pool`, so that describing the v1 service answers too."""
    try:
        pool.FindFileByName(_V1_FILE)
        return
    except KeyError:
        pass
    v1alpha = descriptor_pb2.FileDescriptorProto()
    reflection_pb2.DESCRIPTOR.CopyToProto(v1alpha)
    text = text_format.MessageToString(v1alpha)
    # the package, every type reference (".grpc.reflection.v1alpha.ErrorResponse") and the Go and Java names
    v1 = text_format.Parse(text.replace("v1alpha", "v1"), descriptor_pb2.FileDescriptorProto())
    v1.name = _V1_FILE
    v1.options.ClearField("deprecated")  # v1alpha is deprecated in favour of v1, not v1 itself
    pool.Add(v1)


def enable_reflection(service_names: tuple[str, ...], server: grpc.aio.Server) -> None:
    """Serve reflection (v1 and v1alpha) on `server`, listing `service_names` and both reflection services."""
    pool = descriptor_pool.Default()
    _describe_v1(pool)
    servicer = reflection.aio.ReflectionServicer((*service_names, V1_SERVICE_NAME, V1ALPHA_SERVICE_NAME), pool=pool)
    reflection_pb2_grpc.add_ServerReflectionServicer_to_server(servicer, server)
    method = grpc.stream_stream_rpc_method_handler(
        servicer.ServerReflectionInfo,
        request_deserializer=reflection_pb2.ServerReflectionRequest.FromString,
        response_serializer=reflection_pb2.ServerReflectionResponse.SerializeToString,
    )
    handler = grpc.method_handlers_generic_handler(V1_SERVICE_NAME, {"ServerReflectionInfo": method})
    server.add_generic_rpc_handlers((handler,))
