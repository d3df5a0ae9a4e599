"""Bearer token (UNAUTHENTICATED without it) and TLS with a certificate made here, over real gRPC."""

from __future__ import annotations

import shutil
import subprocess

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from slotvla_client import PolicyClient, PolicyError
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


def _obs(policy):
    s = policy.spec.image_size
    return {c: np.zeros((s, s, 3), np.uint8) for c in policy.spec.cameras}, np.zeros(8, np.float32)


@pytest.fixture(scope="module")
def token_server(policy):
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, token=TOKEN)
    with ServerThread(policy, settings) as srv:
        yield srv


@pytest.mark.parametrize("token", [None, "wrong-token"])
def test_missing_or_wrong_token_is_unauthenticated(token_server, token):
    with PolicyClient(token_server.target, token=token, timeout_s=10) as client:
        with pytest.raises(PolicyError) as err:
            client.model_info()
        assert err.value.code == grpc.StatusCode.UNAUTHENTICATED
        assert "authorization" in err.value.details
        with pytest.raises(PolicyError) as err:
            client.start_episode("open the drawer")
        assert err.value.code == grpc.StatusCode.UNAUTHENTICATED


def test_wrong_token_on_a_stream_is_unauthenticated(token_server):
    from slotvla_client._proto import policy_pb2 as pb
    from slotvla_client._proto import policy_pb2_grpc as pb_grpc

    with grpc.insecure_channel(token_server.target) as channel:
        stub = pb_grpc.PolicyServiceStub(channel)
        with pytest.raises(grpc.RpcError) as err:
            list(stub.StreamEpisode(iter([pb.ActRequest(episode_id="x")]), metadata=(("authorization", "Bearer no"),)))
        assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_right_token_works_and_health_needs_none(token_server, policy):
    with PolicyClient(token_server.target, token=TOKEN, timeout_s=30) as client, client.start_episode("x") as ep:
        assert ep.act(*_obs(policy)).values.shape == (7,)
    with grpc.insecure_channel(token_server.target) as channel:
        status = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10).status
        assert status == health_pb2.HealthCheckResponse.SERVING


@pytest.fixture(scope="module")
def certificate(tmp_path_factory):
    """A self-signed certificate for localhost and 127.0.0.1, made with the openssl command."""
    if shutil.which("openssl") is None:
        pytest.fail("the openssl command is needed to make a test certificate")
    d = tmp_path_factory.mktemp("tls")
    cert, key = d / "server.crt", d / "server.key"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


def test_tls_round_trip(policy, certificate):
    cert, key = certificate
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, tls_cert=cert, tls_key=key)
    with ServerThread(policy, settings) as srv:
        target = f"localhost:{srv.server.port}"
        with PolicyClient(target, tls=cert, timeout_s=30) as client:
            info = client.model_info()
            assert info.variant == policy.spec.variant
            with client.start_episode("open the drawer", seed=0) as ep:
                assert ep.act(*_obs(policy)).values.shape == (7,)
        with PolicyClient(target, timeout_s=5, retries=0) as plaintext:  # a plaintext client gets nowhere
            with pytest.raises(PolicyError) as err:
                plaintext.model_info()
            assert err.value.code == grpc.StatusCode.UNAVAILABLE
        from slotvla_server.healthcheck import main

        assert main(["--target", target, "--tls-ca", str(cert)]) == 0
