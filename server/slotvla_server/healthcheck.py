"""`python -m slotvla_server.healthcheck`: exit 0 when the server's gRPC health service says SERVING.

The container's HEALTHCHECK runs this (no grpc_health_probe binary needed). Where to ask comes from the
server itself: `slotvla serve` writes its ready file (`--ready-file`, or `$SLOTVLA_READY_FILE` as the
image sets it) once SERVING, with the port it bound and its TLS certificate, so the check follows
`--port 46430` or `--tls-cert` given after the image name as well as `SLOTVLA_*` variables. No ready
file yet means not SERVING yet. Without a ready file setting (outside the image) the defaults are
`localhost:$SLOTVLA_PORT` and `$SLOTVLA_TLS_CERT` as the trusted root; a self-signed certificate names
localhost.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

# a server bound to every address (or to loopback) is asked on localhost, the name its certificate has
_LOCAL_HOSTS = ("", "0.0.0.0", "::", "[::]", "127.0.0.1", "::1", "[::1]", "localhost")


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


def endpoint_from_ready_file(path: str) -> tuple[str, str | None]:
    """(target, tls_ca) of the server that wrote `path` (raises FileNotFoundError before it is SERVING)."""
    with open(path) as f:
        ready = json.load(f)
    host = str(ready.get("host") or "")
    host = "localhost" if host in _LOCAL_HOSTS else host
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"  # an IPv6 address in a target
    return f"{host}:{int(ready['port'])}", ready.get("tls_cert") or None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default=None, help="HOST:PORT (default: from the ready file, else localhost)")
    parser.add_argument("--ready-file", default=os.environ.get("SLOTVLA_READY_FILE") or None,
                        help="the server's ready file [SLOTVLA_READY_FILE]")  # fmt: skip
    parser.add_argument("--service", default="", help="service name ('' is the whole server)")
    parser.add_argument("--tls-ca", default=None, help="PEM root certificate [the server's, or SLOTVLA_TLS_CERT]")
    parser.add_argument("--timeout-s", type=float, default=3.0)
    args = parser.parse_args(argv)
    target, tls_ca = args.target, args.tls_ca
    try:
        if target is None and args.ready_file:
            target, served_cert = endpoint_from_ready_file(args.ready_file)
            tls_ca = tls_ca or served_cert
        else:
            target = target or f"localhost:{os.environ.get('SLOTVLA_PORT', '50051')}"
            tls_ca = tls_ca or os.environ.get("SLOTVLA_TLS_CERT") or None
        status = check(target, args.service, tls_ca, args.timeout_s)
    except FileNotFoundError as exc:
        print(f"unhealthy: not SERVING yet ({exc.filename} is written once it is)", file=sys.stderr)
        return 1
    except Exception as exc:  # any failure to get an answer means "unhealthy"
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    print(status)
    return 0 if status == "SERVING" else 1


if __name__ == "__main__":
    sys.exit(main())
