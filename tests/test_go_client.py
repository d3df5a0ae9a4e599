"""A Go client generated from the proto with Debian's toolchain (protoc 3.21, protoc-gen-go 1.28,
protoc-gen-go-grpc 1.0, grpc-go 1.33, Go 1.19) builds offline from Debian's Go sources and runs an
episode against a live server with the actions the Python client gets.

Needs no `M` flags or module setup: the proto's go_package names the import path ("slotvla/v1"), and
the build is GOPATH mode over /usr/share/gocode. golang/protobuf must be Debian's 1.5 (its 1.3, which
apt may pick for grpc-go, cannot decode protoc-gen-go 1.28's messages: it panics on the first answer).

Cost: when the toolchain is missing, apt-get installs it (root only; about 110 MB of packages, 2 min
here), then `go build` compiles grpc-go (1-2 min on 2 cores; later runs use GOCACHE only per test).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from slotvla_client import PolicyClient
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
DEBIAN_PACKAGES = ("golang-go", "protobuf-compiler", "protoc-gen-go", "protoc-gen-go-grpc", "golang-google-grpc-dev",
                   "golang-google-protobuf-dev", "golang-github-golang-protobuf-1-5-dev")
TOKEN = "go-test-token"
INSTRUCTION = "put the black bowl on the plate"


def _missing_packages() -> list[str]:
    missing = []
    for package in DEBIAN_PACKAGES:
        r = subprocess.run(["dpkg-query", "-W", "-f=${Status}", package], capture_output=True, text=True)
        if "install ok installed" not in r.stdout:
            missing.append(package)
    return missing


def _ensure_toolchain() -> None:
    if shutil.which("dpkg-query") is None:
        pytest.fail("the Go client test uses Debian's Go packages (CI runs on Debian)")
    missing = _missing_packages()
    if not missing:
        return
    if os.geteuid() != 0:
        pytest.fail(f"apt-get install {' '.join(missing)} (as root) for the Go client test")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    install = ["apt-get", "install", "-y", "--no-install-recommends", *DEBIAN_PACKAGES]
    if subprocess.run(install, env=env, capture_output=True, timeout=900).returncode != 0:
        subprocess.run(["apt-get", "update"], env=env, capture_output=True, check=True, timeout=300)
        subprocess.run(install, env=env, capture_output=True, check=True, timeout=900)


@pytest.fixture(scope="module")
def go_demo(tmp_path_factory) -> Path:
    """client/go/episode_demo.go built against stubs generated now from proto/ (nothing generated is kept)."""
    _ensure_toolchain()
    gopath = tmp_path_factory.mktemp("gopath")
    src = gopath / "src"
    (src / "slotvla_demo").mkdir(parents=True)
    shutil.copy(ROOT / "client" / "go" / "episode_demo.go", src / "slotvla_demo")
    subprocess.run(["protoc", f"-I{ROOT / 'proto'}", f"--go_out={src}", f"--go-grpc_out={src}",
                    str(ROOT / "proto" / "slotvla" / "v1" / "policy.proto")], check=True, timeout=60)
    assert {p.name for p in (src / "slotvla" / "v1").iterdir()} == {"policy.pb.go", "policy_grpc.pb.go"}
    env = dict(os.environ, GOPATH=f"{gopath}:/usr/share/gocode", GO111MODULE="off", GOFLAGS="", GOPROXY="off",
               GOCACHE=str(gopath / "cache"))
    binary = gopath / "episode_demo"
    done = subprocess.run(["go", "build", "-o", str(binary), "slotvla_demo"], cwd=gopath, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return binary


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "orc_tiny"
    assert main(["init", "--variant", "orc", "--preset", "tiny", "--out", str(out)]) == 0
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, token=TOKEN, warmup=False)
    with ServerThread(SlotVLAPolicy.from_checkpoint(out), settings) as srv:
        yield srv


def run(go_demo: Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(go_demo), *flags], capture_output=True, text=True, timeout=120)


def test_go_client_runs_an_episode_like_the_python_client(go_demo, server):
    done = run(go_demo, "--target", server.target, "--steps", "3", "--seed", "3", "--token", TOKEN)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["steps"] == 3 and result["variant"] == "orc"

    with PolicyClient(server.target, token=TOKEN, timeout_s=30) as client:
        info = client.model_info()
        s = info.image_size
        images = {c: np.full((s, s, 3), 128, np.uint8) for c in info.cameras}
        with client.start_episode(INSTRUCTION, seed=3) as ep:
            here = [ep.act(images, np.zeros(info.proprio_dim, np.float32)).values for _ in range(3)]
    np.testing.assert_allclose(np.asarray(result["actions"], np.float32), np.stack(here), atol=1e-6)


def test_go_client_sees_status_codes_and_refuses_bad_flags(go_demo, server):
    done = run(go_demo, "--target", server.target, "--steps", "1", "--token", "wrong")
    assert done.returncode == 1 and "StartEpisode failed: code 16" in done.stderr  # UNAUTHENTICATED
    done = run(go_demo, "--steps", "0")
    assert done.returncode == 2 and "--steps takes a whole number of steps from 1 to 100000, got 0" in done.stderr
