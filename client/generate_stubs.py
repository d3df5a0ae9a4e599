#!/usr/bin/env python3
"""Regenerate the Python stubs of proto/slotvla/v1/policy.proto into slotvla_client/_proto/.

    python client/generate_stubs.py            # rewrite the committed stubs
    python client/generate_stubs.py --out DIR  # write them elsewhere (the drift test does)

protoc names the modules after the proto's path, `slotvla.v1.policy_pb2`, which would shadow the
project's own `slotvla` package; so the files are flattened into one folder and the generated
absolute import is made relative. Needs grpcio-tools (a development dependency only).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

CLIENT = Path(__file__).resolve().parent
PROTO_ROOT = CLIENT.parent / "proto"
PROTO = "slotvla/v1/policy.proto"
DEFAULT_OUT = CLIENT / "slotvla_client" / "_proto"
GENERATED = ("policy_pb2.py", "policy_pb2.pyi", "policy_pb2_grpc.py")

# protoc writes `from slotvla.v1 import policy_pb2 as slotvla_dot_v1_dot_policy__pb2` in the grpc module
_ABSOLUTE_IMPORT = re.compile(r"^from slotvla\.v1 import (\w+) as (\w+)$", re.MULTILINE)

INIT = '''"""Generated gRPC stubs of proto/slotvla/v1/policy.proto (by client/generate_stubs.py; do not edit)."""

from . import policy_pb2, policy_pb2_grpc

__all__ = ["policy_pb2", "policy_pb2_grpc"]
'''


def generate(out: Path) -> list[Path]:
    """Run protoc on the proto and write the flattened, import-fixed stubs into `out`."""
    from grpc_tools import protoc  # only here: grpcio-tools is not a runtime dependency

    out.mkdir(parents=True, exist_ok=True)
    include = Path(protoc.__file__).resolve().parent / "_proto"  # google/protobuf/*.proto
    with tempfile.TemporaryDirectory() as tmp:
        argv = [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{include}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(PROTO_ROOT / PROTO),
        ]
        if protoc.main(argv) != 0:
            raise RuntimeError(f"protoc failed on {PROTO_ROOT / PROTO}")
        written = []
        for name in GENERATED:
            text = (Path(tmp) / "slotvla" / "v1" / name).read_text()
            text = _ABSOLUTE_IMPORT.sub(r"from . import \1 as \2", text)
            (out / name).write_text(text)
            written.append(out / name)
    (out / "__init__.py").write_text(INIT)
    return [out / "__init__.py", *written]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder to write (default: %(default)s)")
    args = parser.parse_args()
    for path in generate(args.out):
        print(path, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
