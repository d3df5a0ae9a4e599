"""The Node.js side of the tests: node and npm, and client/node's packages as package-lock.json pins them."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

NODE_DIR = Path(__file__).resolve().parents[1] / "client" / "node"
# one file of each package the tests load; any missing means `npm ci` (a fresh clone, or a new pin)
_MARKERS = ("@grpc/grpc-js/package.json", "@grpc/proto-loader/package.json", "@grpc/reflection/package.json")


def ensure_node_modules() -> Path:
    """client/node/node_modules, installed with `npm ci` when a package is missing (about 25 s)."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        raise RuntimeError("node and npm are needed for the Node.js tests (CI has both)")
    modules = NODE_DIR / "node_modules"
    if not all((modules / m).exists() for m in _MARKERS):
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=NODE_DIR, check=True,
                       timeout=600)
    return modules
