"""prepare_libero_process: what a process that uses LIBERO prints when it imports robosuite."""

from __future__ import annotations

import subprocess
import sys


def _import_robosuite(prepare: bool) -> str:
    code = "import robosuite"
    if prepare:
        code = "from slotvla.libero.process_setup import prepare_libero_process; prepare_libero_process(); " + code
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return done.stdout + done.stderr


def test_robosuite_imports_without_its_macro_file_notice_once_prepared():
    assert "private macro file" in _import_robosuite(prepare=False)  # robosuite's own behaviour
    out = _import_robosuite(prepare=True)
    assert "private macro file" not in out and "setup_macros.py" not in out
