"""The evaluator and its benchmark never import torch: they run on simulator-only machines and in Ray workers."""

from __future__ import annotations

import subprocess
import sys

MODULES = [
    "slotvla_eval", "slotvla_eval.config", "slotvla_eval.jobs", "slotvla_eval.policies",
    "slotvla_eval.episode", "slotvla_eval.video", "slotvla_eval.worker", "slotvla_eval.backends",
    "slotvla_eval.scheduler", "slotvla_eval.results", "slotvla_eval.summary", "slotvla_eval.plots",
    "slotvla_eval.progress", "slotvla_eval.runner", "slotvla_eval.command", "slotvla_eval.main_job",
    "slotvla_bench.eval_throughput", "slotvla_bench.commands.eval_bench",
]


def test_no_torch_in_evaluator():
    # A fresh interpreter, so that nothing this test process imported counts.
    code = (
        "import importlib, sys\n"
        f"for m in {MODULES!r}: importlib.import_module(m)\n"
        "import slotvla.libero.env, slotvla.libero.expert\n"
        "try:\n    import slotvla_client\nexcept ImportError:\n    pass\n"
        "bad = sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.'))\n"
        "print('torch modules:', bad[:5])\n"
        "sys.exit(1 if bad else 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_command_module_imports_only_stdlib_at_top_level():
    code = (
        "import sys\nbefore = set(sys.modules)\n"
        "import slotvla_eval.command, slotvla_eval.main_job, slotvla_bench.commands.eval_bench\n"
        "new = {m.split('.')[0] for m in set(sys.modules) - before}\n"
        "heavy = sorted(new & {'numpy', 'grpc', 'libero', 'robosuite', 'mujoco', 'ray', 'torch'})\n"
        "print(heavy)\nsys.exit(1 if heavy else 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
