"""The wire: committed stubs match proto/slotvla/v1/policy.proto, and the proto documents itself."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROTO = ROOT / "proto" / "slotvla" / "v1" / "policy.proto"
STUBS = ROOT / "client" / "slotvla_client" / "_proto"
GENERATED = ("__init__.py", "policy_pb2.py", "policy_pb2.pyi", "policy_pb2_grpc.py")

# Lines that only say which protoc/grpcio-tools made the file; a newer grpcio-tools in a fresh
# environment changes them without any drift in the wire.
_VERSION_LINES = re.compile(
    r"^(# Protobuf Python Version: .*|GRPC_GENERATED_VERSION = .*|    \d+,|    '',)$", re.MULTILINE
)


def _load_generator():
    spec = importlib.util.spec_from_file_location("generate_stubs", ROOT / "client" / "generate_stubs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_stubs_match_a_fresh_generation(tmp_path):
    made_by = re.search(r"GRPC_GENERATED_VERSION = '([^']+)'", (STUBS / "policy_pb2_grpc.py").read_text()).group(1)
    installed = importlib.metadata.version("grpcio-tools")
    # the dev extra pins the generator, so that its formatting cannot pass for drift
    assert installed == made_by, f"stubs were made by grpcio-tools {made_by}, this is {installed}: see pyproject dev"
    _load_generator().generate(tmp_path)
    for name in GENERATED:
        committed = (STUBS / name).read_text()
        fresh = (tmp_path / name).read_text()
        assert _VERSION_LINES.sub("", committed) == _VERSION_LINES.sub("", fresh), (
            f"{name} drifted from {PROTO.relative_to(ROOT)}: run `python client/generate_stubs.py` and commit"
        )


def test_committed_descriptor_is_the_protos(tmp_path):
    """Semantic check (independent of formatting): the serialized descriptors are equal."""
    pytest.importorskip("grpc_tools")
    _load_generator().generate(tmp_path)
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "import importlib; m = importlib.import_module('policy_pb2');"
        "sys.stdout.buffer.write(m.DESCRIPTOR.serialized_pb)"
    )
    # a fresh interpreter: both modules register the same file name in protobuf's default pool
    fresh = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, check=True).stdout
    from slotvla_client._proto import policy_pb2

    assert policy_pb2.DESCRIPTOR.serialized_pb == fresh


def test_stubs_live_inside_slotvla_client_and_do_not_shadow_slotvla():
    from slotvla_client._proto import policy_pb2, policy_pb2_grpc

    import slotvla

    assert Path(policy_pb2.__file__).parent == STUBS
    assert policy_pb2_grpc.PolicyServiceStub.__module__ == "slotvla_client._proto.policy_pb2_grpc"
    assert Path(slotvla.__file__).parent == ROOT / "slotvla"
    assert "slotvla.v1" not in sys.modules
    for name in ("policy_pb2_grpc.py", "policy_pb2.pyi"):
        assert "from slotvla.v1" not in (STUBS / name).read_text()


def _statements_without_comment(text: str) -> list[str]:
    """Fields, rpcs, enum values and messages with neither a comment line above nor one at the end."""
    lines = text.splitlines()
    bad = []
    for i, line in enumerate(lines):
        s = line.strip()
        is_field = re.match(r"^(optional |repeated )?[\w.]+ \w+ = \d+;", s) and not s.startswith("option ")
        is_enum_value = re.match(r"^[A-Z0-9_]+ = \d+;", s)
        is_rpc = s.startswith("rpc ")
        if not (is_field or is_enum_value or is_rpc):
            continue
        if "//" in s:
            continue
        # a comment may sit above, possibly above a run of fields it describes together
        j = i - 1
        while j >= 0 and re.match(r"^(optional |repeated )?[\w.]+ \w+ = \d+;$", lines[j].strip()):
            j -= 1
        if j >= 0 and lines[j].strip().startswith("//"):
            continue
        bad.append(s)
    return bad


def test_every_rpc_and_field_is_commented():
    assert _statements_without_comment(PROTO.read_text()) == []


def test_comment_check_catches_a_bare_field():
    """The documentation check above can fail: a field with no comment is reported."""
    text = "message X {\n  uint32 width = 1;\n}\n"
    assert _statements_without_comment(text) == ["uint32 width = 1;"]


def test_proto_names_its_packages_for_go_java_and_csharp():
    """protoc-gen-go refuses a proto without go_package; Java and C# get stable names, not defaults."""
    from slotvla_client._proto import policy_pb2

    options = policy_pb2.DESCRIPTOR.GetOptions()
    assert options.go_package == "slotvla/v1;slotvlav1"
    assert (options.java_package, options.java_multiple_files, options.java_outer_classname) == (
        "slotvla.v1",
        True,
        "PolicyProto",
    )
    assert options.csharp_namespace == "SlotVla.V1"
