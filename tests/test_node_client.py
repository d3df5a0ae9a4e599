"""Cross-language proof: the Node.js client (@grpc/grpc-js + @grpc/proto-loader, loading proto/)
starts an episode, acts 5 steps and ends it against a live server, and gets the same actions as the
Python client for the same frames and seed."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from slotvla_client import PolicyClient
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

NODE_DIR = Path(__file__).resolve().parents[1] / "client" / "node"
INSTRUCTION = "put the black bowl on the plate"
TOKEN = "node-test-token"


@pytest.fixture(scope="module")
def node_modules():
    """npm packages as pinned by package-lock.json (installed once; node_modules is not committed)."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.fail("node and npm are needed for the Node.js client test (CI has both)")
    marker = NODE_DIR / "node_modules" / "@grpc" / "grpc-js" / "package.json"
    if not marker.exists():
        subprocess.run(
            ["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=NODE_DIR, check=True, timeout=600
        )
    return NODE_DIR / "node_modules"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    policy = SlotVLAPolicy.from_checkpoint(out)
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, token=TOKEN)
    with ServerThread(policy, settings) as srv:
        yield srv


def run_demo(server, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["node", "episode_demo.js", "--target", server.target, *flags],
        cwd=NODE_DIR,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_node_client_runs_an_episode_like_the_python_client(node_modules, server):
    done = run_demo(server, "--steps", "5", "--seed", "3", "--pixel", "128", "--token", TOKEN)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["steps"] == 5 and len(result["actions"]) == 5
    assert result["variant"] == "orc" and result["tokens"]["total"] > result["visual_tokens_per_step"]

    with PolicyClient(server.target, token=TOKEN, timeout_s=30) as client:
        info = client.model_info()
        s = info.image_size
        images = {c: np.full((s, s, 3), 128, np.uint8) for c in info.cameras}
        with client.start_episode(INSTRUCTION, seed=3) as ep:
            python_actions = [ep.act(images, np.zeros(info.proprio_dim, np.float32)).values for _ in range(5)]
    np.testing.assert_allclose(np.asarray(result["actions"], np.float32), np.stack(python_actions), atol=1e-6)


def test_node_client_sees_status_codes(node_modules, server):
    done = run_demo(server, "--steps", "1", "--token", "wrong")
    assert done.returncode == 1
    assert "code 16" in done.stderr  # UNAUTHENTICATED
