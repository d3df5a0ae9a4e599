"""`slotvla eval --ray auto` over a real Ray cluster of two nodes (two `ray start`s on this machine):
the workers run on both nodes and the episode records equal a local run's, timing aside.

The nodes sit on loopback addresses 127.0.0.2 and 127.0.0.3 (Ray rewrites 127.0.0.1 into the machine's
network address), each with its own resources, in a private temp dir (so a plain `ray.init()` elsewhere
on the machine, as `--ray local` does, does not join them), with token authentication (Ray's default)
on. Cost, measured on the 2-core development machine at a load of 14: 54 s to start the two nodes,
226 s for the two 2-episode runs of the scripted expert (Ray's and the local one).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from slotvla_eval.results import read_jsonl

pytestmark = pytest.mark.sim

HEAD_IP, WORKER_IP = "127.0.0.2", "127.0.0.3"
# The same episodes wherever they run; these differ by run and by where the worker was.
TIMING_AND_PLACEMENT = ("wall_s", "started_at", "ended_at", "policy_latency_ms", "latency_steps_ms", "worker",
                        "node_id", "node_ip")
EVAL = ["--policy", "scripted", "--suite", "libero_object", "--tasks", "1,2", "--trials", "1", "--workers", "2",
        "--inflight", "1", "--no-progress", "--no-plots", "--json"]


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _ray_bin() -> str:
    path = Path(sys.executable).with_name("ray")
    return str(path) if path.exists() else shutil.which("ray") or "ray"


def _start_node(args: list[str], env: dict, log: Path) -> subprocess.Popen:
    """`ray start --block ...` as a child: it stops its node's processes when terminated."""
    with open(log, "wb") as f:
        return subprocess.Popen([_ray_bin(), "start", "--block", "--disable-usage-stats", *args], env=env,
                                stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def _stop_node(proc: subprocess.Popen) -> None:
    """SIGTERM: `ray start --block` then stops the processes of its node."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _pids_using(temp_dir: str) -> list[int]:
    """Processes whose command line names our private Ray temp dir (ours only: the dir is fresh)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if temp_dir.encode() in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _agent_ports(ip: str) -> list[str]:
    """Fixed ports for a node's agents: with port 0 the raylet waits for the agents to write theirs to a
    file, and gives up (killing the node) when a loaded machine takes longer than that wait."""
    ports = []
    for flag in ("--dashboard-agent-listen-port", "--dashboard-agent-grpc-port", "--metrics-export-port",
                 "--runtime-env-agent-port"):
        ports += [flag, str(_free_port(ip))]
    return ports


def _raylet_failures(temp_dir: str) -> str:
    """The fatal lines of the raylets' logs: why a node did not come up."""
    lines = []
    for log in sorted(Path(temp_dir).glob("session_latest/logs/raylet*.out")):
        lines += [f"{log.name}: {x[:400]}" for x in log.read_text(errors="replace").splitlines()
                  if " C " in x or "Check failed" in x]
    return "\n".join(lines[-10:])


class NodeDidNotStart(AssertionError):
    """`ray start` exited before its node was up."""


def _wait_started(proc: subprocess.Popen, log: Path, temp_dir: str, timeout_s: float = 300.0) -> None:
    """Until `ray start` says its node is up (registered with the GCS). Reads its log: polling with a
    Ray driver would load the very machine whose agents are being waited for."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if "Ray runtime started" in log.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            tail = log.read_text(errors="replace")[-1500:]
            raise NodeDidNotStart(f"`ray start` ({log.name}) exited with {proc.returncode}:\n{tail}\n"
                                  + _raylet_failures(temp_dir))
        time.sleep(1)
    raise AssertionError(f"`ray start` ({log.name}) did not start its node in {timeout_s:.0f} s")


@pytest.fixture(scope="module")
def ray_cluster():
    """A head on HEAD_IP and a second node on WORKER_IP, 2 CPUs and a resource of its own each."""
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's unix sockets live under it
    # On a loaded machine a node's agents and its registration can take longer than Ray's 30 s waits,
    # after which the raylet kills its node: two minutes where Ray lets us set it.
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_USAGE_STATS_ENABLED="0",
               RAY_agent_register_timeout_ms="120000", RAY_raylet_start_wait_time_s="120")
    port = _free_port(HEAD_IP)
    address = f"{HEAD_IP}:{port}"
    common = ["--num-cpus", "2", "--object-store-memory", str(200 * 2**20)]
    nodes = [_start_node(["--head", "--node-ip-address", HEAD_IP, "--port", str(port), "--temp-dir", temp_dir,
                          "--resources", json.dumps({"slotvla_head": 1}), "--include-dashboard", "false",
                          "--dashboard-port", str(_free_port("127.0.0.1")),
                          "--ray-client-server-port", str(_free_port(HEAD_IP)), *_agent_ports(HEAD_IP), *common],
                         env, Path(temp_dir) / "head.log")]
    try:
        _wait_started(nodes[0], Path(temp_dir) / "head.log", temp_dir)
        for attempt in range(2):  # a raylet that timed out waiting for its agents: once more
            log = Path(temp_dir) / f"node{attempt}.log"
            nodes.append(_start_node(["--address", address, "--node-ip-address", WORKER_IP,
                                      "--resources", json.dumps({"slotvla_second": 1}), *_agent_ports(WORKER_IP),
                                      *common], env, log))
            try:
                _wait_started(nodes[-1], log, temp_dir)
                break
            except NodeDidNotStart:
                if attempt == 1:
                    raise
        yield address, env
    finally:
        for proc in reversed(nodes):
            _stop_node(proc)
        # a node process that outlived its `ray start` (the GCS can take a while): only ours, by id
        for pid in _pids_using(temp_dir):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _eval(out: Path, env: dict, *extra: str) -> tuple[dict, list[dict]]:
    cmd = [sys.executable, "-m", "slotvla.cli", "eval", *EVAL, "--out", str(out), *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout), sorted(read_jsonl(out / "episodes.jsonl"), key=lambda x: (x["task"], x["trial"]))


def _without_timing(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING_AND_PLACEMENT} for r in records]


def test_two_node_ray_eval_uses_both_nodes_and_matches_a_local_run(ray_cluster, tmp_path):
    address, env = ray_cluster
    # `auto` as on a cluster's node: RAY_ADDRESS names the head (else Ray looks for a local head)
    ray_summary, on_ray = _eval(tmp_path / "ray", dict(env, RAY_ADDRESS=address), "--ray", "auto")
    # one actor per node (RayWorker asks for SPREAD placement)
    assert {r["node_ip"] for r in on_ray} == {HEAD_IP, WORKER_IP}
    assert len({r["node_id"] for r in on_ray}) == 2
    assert ray_summary["overall"]["episodes"] == 2 and ray_summary["overall"]["errors"] == 0

    local_summary, local = _eval(tmp_path / "local", env)
    assert all("node_id" not in r for r in local)
    assert _without_timing(on_ray) == _without_timing(local)
    assert [r["success"] for r in local] == [True, True]  # the scripted expert solves both tasks
    assert ray_summary["overall"]["success_rate"] == local_summary["overall"]["success_rate"]
