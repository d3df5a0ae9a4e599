"""slotvla_client on its own: encodings, results, errors, retries, and its light dependencies."""

from __future__ import annotations

import io
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import grpc
import numpy as np
import pytest
from slotvla_client import ActResult, PolicyClient, PolicyError, encode_image, encode_observation
from slotvla_client._proto import policy_pb2 as pb

ROOT = Path(__file__).resolve().parents[1]


def test_raw_encoding_is_the_bytes_row_major():
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    img = encode_image("agentview", rgb)
    assert (img.encoding, img.height, img.width) == (pb.Image.RAW_RGB8, 4, 5)
    assert np.array_equal(np.frombuffer(img.data, np.uint8).reshape(4, 5, 3), rgb)
    # a non-contiguous view (e.g. an upright flip) is sent as the pixels it shows
    flipped = rgb[::-1, ::-1]
    assert (
        np.frombuffer(encode_image("agentview", flipped).data, np.uint8).reshape(4, 5, 3).tolist() == flipped.tolist()
    )


def test_png_round_trips_and_jpeg_is_close():
    pil = pytest.importorskip("PIL.Image")
    rng = np.random.default_rng(0)
    rgb = np.repeat(np.repeat(rng.integers(0, 256, (8, 8, 3), dtype=np.uint8), 4, 0), 4, 1)  # (32, 32, 3)
    png = encode_image("agentview", rgb, "png")
    assert png.encoding == pb.Image.PNG
    assert np.array_equal(np.asarray(pil.open(io.BytesIO(png.data))), rgb)
    y, x = np.mgrid[0:32, 0:32]
    smooth = np.stack([x * 8, y * 8, (x + y) * 4], axis=-1).astype(np.uint8)  # (32, 32, 3) gradients
    jpeg = encode_image("agentview", smooth, "jpeg", jpeg_quality=95)
    decoded = np.asarray(pil.open(io.BytesIO(jpeg.data))).astype(int)
    assert jpeg.encoding == pb.Image.JPEG and np.abs(decoded - smooth).mean() < 4


@pytest.mark.parametrize(
    ("array", "message"),
    [
        (np.zeros((4, 4), np.uint8), r"shape \(4, 4\), expected \(H, W, 3\)"),
        (np.zeros((4, 4, 4), np.uint8), r"shape \(4, 4, 4\), expected \(H, W, 3\)"),
        (np.zeros((4, 4, 3), np.float32), "dtype float32, expected uint8"),
    ],
)
def test_bad_frames_are_refused_before_sending(array, message):
    with pytest.raises(ValueError, match=message):
        encode_image("agentview", array)


def test_observation_needs_a_dict_of_cameras():
    obs = encode_observation({"agentview": np.zeros((2, 2, 3), np.uint8)}, [1, 2, 3])
    assert [i.camera for i in obs.images] == ["agentview"] and list(obs.proprio) == [1, 2, 3]
    with pytest.raises(TypeError, match="expected a dict"):
        encode_observation([np.zeros((2, 2, 3), np.uint8)], [0.0])
    with pytest.raises(ValueError, match="encoding is 'webp'"):
        encode_image("agentview", np.zeros((2, 2, 3), np.uint8), "webp")


def test_act_result_unpacks_the_response():
    msg = pb.ActResponse(
        episode_id="e",
        step=3,
        action=pb.Action(
            values=[0.1] * 7,
            tokens=pb.TokenCounts(object=4, relation=24, language=7, total=35),
            timing=pb.Timing(queue_ms=1.5, inference_ms=10.0, batch_size=4),
            explanation=pb.Explanation(boxes=[0.5] * 8, objectness=[0.1, 0.9], relevance=[0.2, 0.8], kept=[1]),
        ),
    )
    r = ActResult.from_proto(msg, round_trip_ms=12.0)
    assert r.step == 3 and r.values.shape == (7,) and r.values.dtype == np.float32
    assert r.tokens == {"object": 4, "relation": 24, "dense": 0, "language": 7, "total": 35}
    assert (r.queue_ms, r.inference_ms, r.batch_size, r.round_trip_ms) == (1.5, 10.0, 4, 12.0)
    assert r.explanation.boxes.shape == (2, 4) and r.explanation.kept.tolist() == [1]
    assert ActResult.from_proto(pb.ActResponse(action=pb.Action(values=[0] * 7)), 1.0).explanation is None


def test_policy_error_is_an_rpc_error_with_attributes():
    err = PolicyError(grpc.StatusCode.NOT_FOUND, "episode_id 'x' is not a live episode")
    assert isinstance(err, grpc.RpcError)
    assert err.code == grpc.StatusCode.NOT_FOUND and "episode_id" in err.details
    assert str(err).startswith("NOT_FOUND: ")


def test_unreachable_server_is_unavailable_after_retries():
    with PolicyClient("127.0.0.1:1", timeout_s=2.0, retries=2) as client, pytest.raises(PolicyError) as err:
        client.model_info()
    assert err.value.code == grpc.StatusCode.UNAVAILABLE


def test_bad_client_arguments():
    with pytest.raises(ValueError, match="timeout_s"):
        PolicyClient("127.0.0.1:1", timeout_s=0)
    with pytest.raises(ValueError, match="retries"):
        PolicyClient("127.0.0.1:1", retries=-1)


def test_client_imports_without_torch_or_the_server():
    code = (
        "import sys\n"
        "for blocked in ('torch', 'slotvla_server', 'libero', 'mujoco', 'PIL'):\n"
        "    sys.modules[blocked] = None\n"  # any import of them now raises ImportError
        "import slotvla_client\n"
        "from slotvla_client import PolicyClient, encode_observation\n"
        "import numpy as np\n"
        "encode_observation({'agentview': np.zeros((2, 2, 3), np.uint8)}, [0.0])\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"


def test_client_package_declares_only_light_dependencies(tmp_path):
    meta = tomllib.loads((ROOT / "client" / "pyproject.toml").read_text())
    deps = {d.split(">")[0].split("=")[0].split("<")[0].strip() for d in meta["project"]["dependencies"]}
    assert deps == {"grpcio", "protobuf", "numpy"}
    pytest.importorskip("setuptools")
    src = tmp_path / "client"  # a copy, so the build leaves nothing in the work tree
    shutil.copytree(ROOT / "client", src, ignore=shutil.ignore_patterns("node", "__pycache__", "build", "*.egg-info"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(src),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("slotvla_client-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("policy_pb2.py", "policy_pb2.pyi", "policy_pb2_grpc.py"):
        assert f"slotvla_client/_proto/{f}" in names
    assert "slotvla_client/py.typed" in names and not any(n.startswith("slotvla/") for n in names)
