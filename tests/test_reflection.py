"""Server reflection answers under `grpc.reflection.v1` (what newer tools ask for) as under v1alpha: a
v1 client made from the upstream proto lists the services and gets the files defining them."""

from __future__ import annotations

import base64
import json
import os
import subprocess
from pathlib import Path

import grpc
import pytest
from _node import ensure_node_modules
from google.protobuf import descriptor_pb2
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from slotvla_server.app import ServerThread
from slotvla_server.settings import ServerSettings

V1_CLIENT = Path(__file__).resolve().parent / "reflection_v1_client.js"
TOKEN = "reflection-test-token"
SERVICES = {"slotvla.v1.PolicyService", "grpc.health.v1.Health", "grpc.reflection.v1.ServerReflection",
            "grpc.reflection.v1alpha.ServerReflection"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from slotvla.cli import main
    from slotvla.policy import SlotVLAPolicy

    out = tmp_path_factory.mktemp("ckpt") / "oc_tiny"
    assert main(["init", "--variant", "oc", "--preset", "tiny", "--out", str(out)]) == 0
    settings = ServerSettings(host="127.0.0.1", port=0, metrics_port=-1, token=TOKEN, warmup=False)
    with ServerThread(SlotVLAPolicy.from_checkpoint(out), settings) as srv:
        yield srv


def v1_client(server, *symbols: str, token: str = TOKEN) -> subprocess.CompletedProcess:
    modules = ensure_node_modules()
    return subprocess.run(["node", str(V1_CLIENT), server.target, token, *symbols], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ, NODE_PATH=str(modules)))


def test_a_v1_client_lists_the_services_and_gets_their_files(server):
    done = v1_client(server, "slotvla.v1.PolicyService", "grpc.reflection.v1.ServerReflection")
    assert done.returncode == 0, done.stderr
    answer = json.loads(done.stdout)
    assert set(answer["services"]) == SERVICES

    def first_file(symbol: str) -> descriptor_pb2.FileDescriptorProto:
        return descriptor_pb2.FileDescriptorProto.FromString(base64.b64decode(answer["files"][symbol][0]))

    policy = first_file("slotvla.v1.PolicyService")
    assert policy.name == "slotvla/v1/policy.proto" and policy.package == "slotvla.v1"
    assert {"StartEpisode", "Act", "EndEpisode"} <= {m.name for m in policy.service[0].method}
    v1 = first_file("grpc.reflection.v1.ServerReflection")
    assert (v1.name, v1.package) == ("grpc/reflection/v1/reflection.proto", "grpc.reflection.v1")
    assert v1.service[0].method[0].input_type == ".grpc.reflection.v1.ServerReflectionRequest"


def test_v1_reflection_needs_the_token_like_every_other_call(server):
    done = v1_client(server, token="wrong")
    assert done.returncode == 1 and "code 16" in done.stderr  # UNAUTHENTICATED


def test_v1alpha_still_answers_the_same_list(server):
    with grpc.insecure_channel(server.target) as channel:
        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        request = reflection_pb2.ServerReflectionRequest(list_services="")
        answers = list(stub.ServerReflectionInfo(iter([request]), metadata=[("authorization", f"Bearer {TOKEN}")],
                                                 timeout=20))
    assert {s.name for s in answers[0].list_services_response.service} == SERVICES
