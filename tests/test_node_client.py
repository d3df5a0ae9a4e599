"""Cross-language proof: the Node.js client (@grpc/grpc-js + @grpc/proto-loader, loading the proto)
starts an episode, acts 5 steps and ends it against a live server, and gets the same actions as the
Python client for the same frames and seed; its CLI refuses bad flags by name.

Cost: `npm ci` in client/node once (about 25 s, from the npm registry).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from _node import NODE_DIR, ensure_node_modules
from slotvla_client import PolicyClient
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

ROOT = Path(__file__).resolve().parents[1]
INSTRUCTION = "put the black bowl on the plate"
TOKEN = "node-test-token"


@pytest.fixture(scope="module")
def node_modules():
    """npm packages as pinned by package-lock.json (installed once; node_modules is not committed)."""
    try:
        return ensure_node_modules()
    except RuntimeError as e:
        pytest.fail(str(e))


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


def run_demo(server, *flags: str, cwd: Path = NODE_DIR, demo: str = "episode_demo.js") -> subprocess.CompletedProcess:
    target = ["--target", server.target] if server is not None else []
    return subprocess.run(
        ["node", demo, *target, *flags],
        cwd=cwd,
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


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--pixel", "300"], "--pixel takes a grey level from 0 to 255, got '300'"),
        (["--steps", ""], "--steps takes a whole number of steps from 1 to 100000, got ''"),
        (["--steps", "five"], "--steps takes a whole number of steps from 1 to 100000, got 'five'"),
        (["--steps", "1e3"], "--steps takes a whole number of steps from 1 to 100000, got '1e3'"),
        (["--steps"], "--steps needs a value"),
        (["--seed", "-1"], "--seed takes a whole number from 0 to 4294967295 (uint32), got '-1'"),
        (["--target", ""], "--target takes a non-empty string, got ''"),
        (["--frames", "2"], "unknown flag --frames; expected one of --target, --steps"),
    ],
)
def test_node_cli_refuses_bad_flags_by_name(node_modules, flags, message):
    done = run_demo(None, *flags)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and done.stdout == ""
