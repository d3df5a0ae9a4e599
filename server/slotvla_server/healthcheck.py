"""`python -m slotvla_server.healthcheck`: exit 0 when the server's gRPC health service says SERVING.

The container's HEALTHCHECK runs this (no grpc_health_probe binary needed). Defaults follow the
server's own settings: `localhost:$SLOTVLA_PORT`, TLS with `$SLOTVLA_TLS_CERT` as the trusted root
when the server serves TLS (a self-signed certificate names localhost).
"""

from __future__ import annotations

import argparse
import os
import sys


def check(target: str, service: str = "", tls_ca: str | None = None, timeout_s: float = 3.0) -> str:
    """The health status name ("SERVING", "NOT_SERVING", ...) of `service` at `target`."""
    import grpc
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    if tls_ca:
        with open(tls_ca, "rb") as f:
            channel = grpc.secure_channel(target, grpc.ssl_channel_credentials(root_certificates=f.read()))
    else:
        channel = grpc.insecure_channel(target)
    with channel:
        stub = health_pb2_grpc.HealthStub(channel)
        response = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=timeout_s)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default=f"localhost:{os.environ.get('SLOTVLA_PORT', '50051')}")
    parser.add_argument("--service", default="", help="service name ('' is the whole server)")
    parser.add_argument("--tls-ca", default=os.environ.get("SLOTVLA_TLS_CERT") or None, help="PEM root certificate")
    parser.add_argument("--timeout-s", type=float, default=3.0)
    args = parser.parse_args(argv)
    try:
        status = check(args.target, args.service, args.tls_ca, args.timeout_s)
    except Exception as exc:  # any failure to get an answer means "unhealthy"
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    print(status)
    return 0 if status == "SERVING" else 1


if __name__ == "__main__":
    sys.exit(main())
