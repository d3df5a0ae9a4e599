"""Bad requests get INVALID_ARGUMENT or RESOURCE_EXHAUSTED naming the field, and the server keeps
serving the other episodes (real gRPC on loopback, real tiny checkpoint)."""

from __future__ import annotations

import io

import grpc
import numpy as np
import pytest
from slotvla_client import PolicyClient
from slotvla_client._proto import policy_pb2 as pb
from slotvla_client._proto import policy_pb2_grpc as pb_grpc
from slotvla_client.images import encode_image
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

MAX_BYTES = 256 * 1024


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    return SlotVLAPolicy.from_checkpoint(out)


@pytest.fixture(scope="module")
def server(policy):
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, max_message_bytes=MAX_BYTES)
    with ServerThread(policy, settings) as srv:
        yield srv


@pytest.fixture(scope="module")
def stub(server):
    channel = grpc.insecure_channel(server.target, options=[("grpc.max_send_message_length", 64 * 2**20)])
    yield pb_grpc.PolicyServiceStub(channel)
    channel.close()


@pytest.fixture(scope="module")
def bystander(server, policy):
    """An episode that keeps stepping between the bad calls: the server must keep serving it."""
    client = PolicyClient(server.target, timeout_s=30)
    ep = client.start_episode("stack the blocks", seed=0)
    size = policy.spec.image_size

    def step():
        r = ep.act({c: np.full((size, size, 3), 90, np.uint8) for c in policy.spec.cameras}, np.zeros(8, np.float32))
        assert r.values.shape == (7,)

    yield step
    ep.end()
    client.close()


def good_images(policy) -> list[pb.Image]:
    s = policy.spec.image_size
    return [encode_image(c, np.zeros((s, s, 3), np.uint8)) for c in policy.spec.cameras]


def act_error(stub, policy, images=None, proprio=None) -> grpc.RpcError:
    started = stub.StartEpisode(pb.StartEpisodeRequest(instruction="open the drawer"))
    obs = pb.Observation(
        images=good_images(policy) if images is None else images,
        proprio=[0.0] * policy.spec.proprio_dim if proprio is None else proprio,
    )
    try:
        with pytest.raises(grpc.RpcError) as err:
            stub.Act(pb.ActRequest(episode_id=started.episode_id, step=0, observation=obs), timeout=30)
        return err.value
    finally:
        stub.EndEpisode(pb.EndEpisodeRequest(episode_id=started.episode_id))


def _png(array: np.ndarray, mode: str) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array, mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def _cases(policy):
    s = policy.spec.image_size
    cam = policy.spec.cameras[0]
    p = policy.spec.proprio_dim
    yield "wrong image size", {"images": [encode_image(cam, np.zeros((s // 2, s, 3), np.uint8))]}, f"is {s // 2}x{s}"
    rgba = pb.Image(camera=cam, encoding=pb.Image.RAW_RGB8, height=s, width=s, data=bytes(s * s * 4))
    yield "RAW with 4 channels", {"images": [rgba]}, "has 4 channels"
    png_rgba = pb.Image(camera=cam, encoding=pb.Image.PNG, data=_png(np.zeros((s, s, 4), np.uint8), "RGBA"))
    yield "PNG with alpha", {"images": [png_rgba]}, "mode RGBA (4 channels)"
    bad_jpeg = pb.Image(camera=cam, encoding=pb.Image.JPEG, data=b"\xff\xd8\xff\xe0 this is not a jpeg")
    yield "undecodable JPEG", {"images": [bad_jpeg]}, "not a decodable JPEG"
    unspecified = pb.Image(camera=cam, height=s, width=s, data=bytes(s * s * 3))
    yield "no encoding", {"images": [unspecified]}, ".encoding is 0"
    other = encode_image("left_wrist", np.zeros((s, s, 3), np.uint8))
    yield "unknown camera", {"images": [other]}, "camera 'left_wrist'"
    yield "missing camera", {"images": []}, "lacks camera"
    nan = [0.0] * p
    nan[3] = float("nan")
    yield "NaN proprio", {"proprio": nan}, "non-finite values (NaN or inf) at index [3]"
    yield "short proprio", {"proprio": [0.0] * (p - 1)}, f"has {p - 1} values, the model expects {p}"


def test_each_bad_observation_names_its_field_and_others_keep_going(stub, policy, bystander):
    pytest.importorskip("PIL")
    for name, fields, expected in _cases(policy):
        err = act_error(stub, policy, **fields)
        assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, name
        assert "observation." in err.details() and expected in err.details(), (name, err.details())
        bystander()


@pytest.mark.parametrize("instruction", ["", "   "])
def test_empty_instruction_is_invalid_argument(stub, instruction, bystander):
    with pytest.raises(grpc.RpcError) as err:
        stub.StartEpisode(pb.StartEpisodeRequest(instruction=instruction), timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "instruction is empty" in err.value.details()
    bystander()


def test_bad_episode_id_is_invalid_argument(stub):
    with pytest.raises(grpc.RpcError) as err:
        stub.StartEpisode(pb.StartEpisodeRequest(instruction="open the drawer", episode_id="a b/c"), timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "episode_id" in err.value.details()


def test_oversized_message_is_resource_exhausted_with_the_limit(stub, policy, bystander):
    s = policy.spec.image_size
    cam = policy.spec.cameras[0]
    # just over max_message_bytes: the service's own check, which names the limit
    big = pb.Image(camera=cam, encoding=pb.Image.PNG, data=bytes(MAX_BYTES + 10))
    err = act_error(stub, policy, images=[big])
    assert err.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "ActRequest is" in err.details() and f"at most {MAX_BYTES} (max_message_bytes)" in err.details()
    bystander()
    # far over it: gRPC itself refuses to read the message
    huge = pb.Image(camera=cam, encoding=pb.Image.RAW_RGB8, height=s, width=s, data=bytes(3 * MAX_BYTES))
    err = act_error(stub, policy, images=[huge])
    assert err.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    bystander()
