"""Hostile input over real gRPC on loopback: bytes that are no request, values far too long, proprio far
outside the robot's reach. Each gets the code the proto documents, a short message naming the field,
no traceback in the server log, and a place in the metrics."""

from __future__ import annotations

import logging

import grpc
import numpy as np
import pytest
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client._proto import policy_pb2_grpc as pb_grpc
from slotvla_client.images import encode_image
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

TOKEN = "hostile-test-token"
ACT = "/slotvla.v1.PolicyService/Act"
STREAM = "/slotvla.v1.PolicyService/StreamEpisode"
START = "/slotvla.v1.PolicyService/StartEpisode"
AUTH = (("authorization", f"Bearer {TOKEN}"),)
# ActRequest with field 1 (episode_id) holding two bytes that are not UTF-8
BAD_UTF8 = b"\x0a\x02\xff\xfe"
GARBAGE = [b"\xff\xff\xff\xff", b"\x0a\x7f", BAD_UTF8, b"\x1a\x05\x0a\x03abc\x00\x01"]


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


@pytest.fixture(scope="module")
def server(policy):
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, token=TOKEN, warmup=False)
    with ServerThread(policy, settings) as srv:
        yield srv


@pytest.fixture(scope="module")
def channel(server):
    with grpc.insecure_channel(server.target) as ch:
        yield ch


def counted(server, name: str, **labels) -> float:
    return server.server.metrics.registry.get_sample_value(name, labels) or 0.0


def raw_error(channel, method: str, body: bytes, metadata=AUTH, stream: bool = False) -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as err:
        if stream:
            call = channel.stream_stream(method, request_serializer=None, response_deserializer=None)
            list(call(iter([body]), metadata=metadata, timeout=30))
        else:
            channel.unary_unary(method, request_serializer=None, response_deserializer=None)(
                body, metadata=metadata, timeout=30
            )
    return err.value


def assert_no_traceback(caplog) -> None:
    for record in caplog.records:
        assert record.exc_info is None and "Traceback" not in record.getMessage(), record.getMessage()


@pytest.mark.parametrize("body", GARBAGE)
def test_bytes_that_are_no_request_are_invalid_argument_and_counted(server, channel, body, caplog):
    caplog.set_level(logging.DEBUG)
    before = counted(server, "slotvla_errors_total", method="Act", code="INVALID_ARGUMENT")
    calls = counted(server, "slotvla_requests_total", method="Act")
    err = raw_error(channel, ACT, body)
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "request is not a valid slotvla.v1.ActRequest" in err.details()
    err = raw_error(channel, STREAM, body, stream=True)
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "not a valid slotvla.v1.ActRequest" in err.details()
    assert counted(server, "slotvla_errors_total", method="Act", code="INVALID_ARGUMENT") == before + 1
    assert counted(server, "slotvla_requests_total", method="Act") == calls + 1
    assert_no_traceback(caplog)


@pytest.mark.parametrize("metadata", [(), (("authorization", "Bearer wrong"),)])
def test_without_the_token_nothing_is_decoded_and_the_answer_is_unauthenticated(server, channel, metadata, caplog):
    caplog.set_level(logging.DEBUG)
    calls = counted(server, "slotvla_requests_total", method="Act")
    for body in GARBAGE:
        assert raw_error(channel, ACT, body, metadata).code() == grpc.StatusCode.UNAUTHENTICATED
        assert raw_error(channel, STREAM, body, metadata, stream=True).code() == grpc.StatusCode.UNAUTHENTICATED
    assert counted(server, "slotvla_requests_total", method="Act") == calls + len(GARBAGE)
    assert_no_traceback(caplog)


def _observation(policy, camera: str | None = None, proprio=None) -> pb.Observation:
    s = policy.spec.image_size
    images = [encode_image(c, np.zeros((s, s, 3), np.uint8)) for c in policy.spec.cameras]
    if camera is not None:
        images[0].camera = camera
    return pb.Observation(images=images, proprio=[0.0] * policy.spec.proprio_dim if proprio is None else proprio)


def _act_error(stub, request) -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as err:
        stub.Act(request, metadata=AUTH, timeout=30)
    return err.value


def test_long_values_are_cut_in_the_message_and_keep_their_code(server, channel, policy):
    stub = pb_grpc.PolicyServiceStub(channel)
    long_id = "e" * 20_000
    err = _act_error(stub, pb.ActRequest(episode_id=long_id, step=0, observation=_observation(policy)))
    assert err.code() == grpc.StatusCode.NOT_FOUND
    assert "episode_id" in err.details() and "20000 characters" in err.details() and len(err.details()) < 1024

    started = stub.StartEpisode(pb.StartEpisodeRequest(instruction="open the drawer"), metadata=AUTH, timeout=30)
    request = pb.ActRequest(episode_id=started.episode_id, step=0, observation=_observation(policy, "c" * 20_000))
    err = _act_error(stub, request)
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "observation.images" in err.details() and "20000 characters" in err.details()
    assert len(err.details()) < 1024

    with pytest.raises(grpc.RpcError) as bad_id:
        stub.StartEpisode(pb.StartEpisodeRequest(instruction="x", episode_id="/" * 20_000), metadata=AUTH, timeout=30)
    assert bad_id.value.code() == grpc.StatusCode.INVALID_ARGUMENT and len(bad_id.value.details()) < 1024


def test_undecodable_image_bytes_are_described_not_shown_as_an_object(server, channel, policy):
    stub = pb_grpc.PolicyServiceStub(channel)
    started = stub.StartEpisode(pb.StartEpisodeRequest(instruction="open the drawer"), metadata=AUTH, timeout=30)
    obs = _observation(policy)
    obs.images[0].encoding = pb.Image.PNG
    obs.images[0].data = b"\x00\x01\x02garbage" * 10
    err = _act_error(stub, pb.ActRequest(episode_id=started.episode_id, step=0, observation=obs))
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert " at 0x" not in err.details() and "object" not in err.details()
    assert "100 bytes" in err.details() and "000102" in err.details()


@pytest.mark.parametrize(("index", "value"), [(0, 3.4e38), (4, -50.0), (7, 2.0)])
def test_proprio_outside_its_physical_range_names_the_index(server, channel, policy, index, value):
    stub = pb_grpc.PolicyServiceStub(channel)
    started = stub.StartEpisode(pb.StartEpisodeRequest(instruction="open the drawer"), metadata=AUTH, timeout=30)
    proprio = [0.0] * policy.spec.proprio_dim
    proprio[index] = value
    err = _act_error(
        stub, pb.ActRequest(episode_id=started.episode_id, step=0, observation=_observation(policy, proprio=proprio))
    )
    assert err.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert f"observation.proprio[{index}]" in err.details() and "expected" in err.details()
    # a value inside the range still steps
    proprio[index] = 0.01
    ok = stub.Act(
        pb.ActRequest(episode_id=started.episode_id, step=0, observation=_observation(policy, proprio=proprio)),
        metadata=AUTH,
        timeout=30,
    )
    assert len(ok.action.values) == 7
