"""The Python client installs on its own: `pip wheel ./client` makes a wheel that, installed into a
fresh virtual environment holding nothing else of the project (no torch, no server, no simulator),
runs an episode against a live server over loopback and gets the actions the in-repository client gets.

Cost: about a minute. pip builds the wheel in an isolated environment (setuptools from PyPI) and the
fresh venv downloads grpcio, protobuf and numpy (about 45 MB, from pip's cache after the first run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from slotvla_client import PolicyClient
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

CLIENT_DIR = Path(__file__).resolve().parents[1] / "client"
INSTRUCTION = "put the black bowl on the plate"
TOKEN = "wheel-test-token"

# Run by the fresh venv's python in an empty folder: one 3-step episode, then what the venv holds.
EPISODE = """
import importlib.metadata, importlib.util, json, sys
import numpy as np
import slotvla_client
from slotvla_client import PolicyClient

target, token = sys.argv[1], sys.argv[2]
with PolicyClient(target, token=token, timeout_s=30) as client:
    info = client.model_info()
    s = info.image_size
    images = {c: np.full((s, s, 3), 128, np.uint8) for c in info.cameras}
    with client.start_episode("put the black bowl on the plate", seed=3) as ep:
        actions = [ep.act(images, np.zeros(info.proprio_dim, np.float32)).values.tolist() for _ in range(3)]
print(json.dumps({
    "actions": actions,
    "module": slotvla_client.__file__,
    "dists": sorted(d.metadata["Name"].lower() for d in importlib.metadata.distributions()),
    "torch": importlib.util.find_spec("torch") is not None,
    "slotvla": importlib.util.find_spec("slotvla") is not None,
}))
"""


def _clean_env() -> dict:
    """This environment minus what would let the venv see the repository or the shared venv."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(CLIENT_DIR)],
                          capture_output=True, text=True, timeout=300, env=_clean_env())
    assert done.returncode == 0, done.stderr[-3000:]
    (path,) = out.glob("slotvla_client-*.whl")
    return path


@pytest.fixture(scope="module")
def venv_python(wheel, tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120, env=_clean_env())
    python = venv / "bin" / "python"
    done = subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(wheel)],
                          capture_output=True, text=True, timeout=600, env=_clean_env())
    assert done.returncode == 0, done.stderr[-3000:]
    return python


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, token=TOKEN, warmup=False)
    with ServerThread(SlotVLAPolicy.from_checkpoint(out), settings) as srv:
        yield srv


def test_wheel_holds_the_client_and_its_stubs_only(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    packages = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert packages == {"slotvla_client"}
    assert {"slotvla_client/_proto/policy_pb2.py", "slotvla_client/_proto/policy_pb2_grpc.py",
            "slotvla_client/py.typed"} <= set(names)


def test_wheel_in_a_fresh_venv_runs_an_episode_like_the_repository_client(venv_python, server, tmp_path):
    done = subprocess.run([str(venv_python), "-c", EPISODE, server.target, TOKEN], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env=_clean_env())
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout)
    assert Path(result["module"]).is_relative_to(venv_python.parents[1])  # the installed wheel, not the checkout
    assert not result["torch"] and not result["slotvla"]
    assert "slotvla-client" in result["dists"] and not {"torch", "slotvla"} & set(result["dists"])

    with PolicyClient(server.target, token=TOKEN, timeout_s=30) as client:
        info = client.model_info()
        s = info.image_size
        images = {c: np.full((s, s, 3), 128, np.uint8) for c in info.cameras}
        with client.start_episode(INSTRUCTION, seed=3) as ep:
            here = [ep.act(images, np.zeros(info.proprio_dim, np.float32)).values for _ in range(3)]
    np.testing.assert_allclose(np.asarray(result["actions"], np.float32), np.stack(here), atol=1e-6)
