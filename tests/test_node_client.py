"""Cross-language proof: the Node.js client (@grpc/grpc-js + @grpc/proto-loader, loading the proto)
starts an episode, acts 5 steps and ends it against a live server, and gets the same actions as the
Python client for the same frames and seed; packed with `npm pack` and installed into an empty folder,
it runs from there on its bundled proto; its CLI refuses bad flags by name.

Cost: `npm ci` in client/node once (about 25 s) and `npm install` of the tarball (about 10 s), both
from the npm registry.
"""

from __future__ import annotations

import json
import subprocess
import tarfile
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


@pytest.fixture(scope="module")
def packed_install(node_modules, tmp_path_factory):
    """`npm pack` of client/node, installed with `npm install TARBALL` into an empty folder."""
    packs = tmp_path_factory.mktemp("pack")
    done = subprocess.run(["npm", "pack", "--pack-destination", str(packs), "--loglevel=error"], cwd=NODE_DIR,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (tarball,) = packs.glob("slotvla-client-node-*.tgz")
    assert not (NODE_DIR / "proto").exists()  # postpack removed the copy; the repository keeps one proto
    app = tmp_path_factory.mktemp("app")
    done = subprocess.run(["npm", "install", str(tarball), "--no-audit", "--no-fund", "--loglevel=error"], cwd=app,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return tarball, app


def test_packed_package_carries_the_proto_and_only_the_client(packed_install):
    tarball, _ = packed_install
    with tarfile.open(tarball) as tar:
        names = set(tar.getnames())
        bundled = tar.extractfile("package/proto/slotvla/v1/policy.proto").read()
    assert names == {"package/package.json", "package/policy_client.js", "package/episode_demo.js",
                     "package/proto/slotvla/v1/policy.proto"}
    assert bundled == (ROOT / "proto" / "slotvla" / "v1" / "policy.proto").read_bytes()


def test_packed_package_runs_an_episode_from_an_empty_folder(packed_install, server):
    _, app = packed_install
    installed = app / "node_modules" / "slotvla-client-node"
    assert (installed / "proto" / "slotvla" / "v1" / "policy.proto").exists()
    assert not (app / "proto").exists()  # ../../proto from the installed package: nothing to fall back on
    done = run_demo(server, "--steps", "3", "--seed", "3", "--token", TOKEN, cwd=app,
                    demo=str(app / "node_modules" / ".bin" / "slotvla-episode-demo"))
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["steps"] == 3 and len(result["actions"]) == 3 and len(result["actions"][0]) == 7
    # the same episode through the repository's copy of the client: the same actions
    here = json.loads(run_demo(server, "--steps", "3", "--seed", "3", "--token", TOKEN).stdout)
    np.testing.assert_allclose(np.asarray(result["actions"]), np.asarray(here["actions"]), atol=1e-6)


def test_node_client_sends_the_episode_key_on_every_call_of_an_episode(node_modules):
    """A balancer hashes on `slotvla-episode`: the Node client must send it as the Python client does."""
    from concurrent import futures

    import grpc
    from slotvla_client import EPISODE_KEY
    from slotvla_client._proto import policy_pb2 as pb

    seen: list[tuple[str, str | None, str]] = []  # (method, routing key, episode id in the request)
    answers = {"StartEpisode": (pb.StartEpisodeRequest, pb.StartEpisodeResponse),
               "Act": (pb.ActRequest, pb.ActResponse), "EndEpisode": (pb.EndEpisodeRequest, pb.EndEpisodeResponse)}

    def recorder(name, response_type):
        def handle(request, context):
            key = dict(context.invocation_metadata()).get(EPISODE_KEY)
            seen.append((name, key, request.episode_id))
            return response_type(episode_id=request.episode_id) if name == "StartEpisode" else response_type()
        return handle

    handlers = {name: grpc.unary_unary_rpc_method_handler(recorder(name, resp), request_deserializer=req.FromString,
                                                          response_serializer=resp.SerializeToString)
                for name, (req, resp) in answers.items()}
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler("slotvla.v1.PolicyService", handlers),))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    script = f"""
const {{ PolicyClient }} = require('./policy_client');
(async () => {{
  const c = new PolicyClient('127.0.0.1:{port}');
  for (const id of [undefined, 'chosen-id']) {{
    const ep = await c.startEpisode('do it', {{ episodeId: id }});
    await c.act(ep.episode_id, 0, [{{ camera: 'agentview', rgb: new Uint8Array(12), height: 2, width: 2 }}], [0]);
    await c.endEpisode(ep.episode_id);
  }}
  c.close();
}})().catch((e) => {{ console.error(e); process.exit(1); }});
"""
    try:
        done = subprocess.run(["node", "-e", script], cwd=NODE_DIR, capture_output=True, text=True, timeout=60)
    finally:
        server.stop(0)
    assert done.returncode == 0, done.stderr
    assert [name for name, _, _ in seen] == ["StartEpisode", "Act", "EndEpisode"] * 2
    first, second = seen[:3], seen[3:]
    assert len(first[0][2]) == 32  # a fresh id chosen by the client before StartEpisode
    for calls in (first, second):
        ids = {episode for _, _, episode in calls}
        assert len(ids) == 1 and all(key == episode for _, key, episode in calls)
    assert second[0][2] == "chosen-id"
