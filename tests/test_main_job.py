"""The main job (`python3 dev.py run`): which checkpoint it serves, how its results name it, and a clear
error where there is none. The full job (a LIBERO evaluation) runs with `-m sim`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from slotvla_eval.main_job import CheckpointNotFound, checkpoint_label, main, resolve_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def test_the_default_checkpoint_is_found_under_the_current_directory_not_the_library(tmp_path):
    assert resolve_checkpoint(None, cwd=ROOT) == ROOT / "checkpoints" / "slotvla-orc-tiny"
    with pytest.raises(CheckpointNotFound, match="run from the repository root, or give --checkpoint DIR") as err:
        resolve_checkpoint(None, cwd=tmp_path)
    assert str(tmp_path / "checkpoints" / "slotvla-orc-tiny") in str(err.value)


def test_a_checkpoint_folder_without_weights_is_refused_naming_it(tmp_path, capsys):
    assert main(["--checkpoint", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"--checkpoint {tmp_path}: no model.safetensors there" in err


def test_results_are_labelled_with_the_checkpoint_folder_and_digest():
    digest = "sha256:0123456789abcdef0123456789abcdef"
    assert checkpoint_label(Path("runs/libero_goal/orc"), digest) == "orc (sha256:0123456789ab)"


@pytest.mark.sim
@pytest.mark.slow
def test_the_main_job_serves_evaluates_and_names_the_checkpoint_in_its_summary(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "main"
    assert main(["--tasks", "1", "--trials", "1", "--workers", "1", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"]["label"].startswith("slotvla-orc-tiny (sha256:")
    assert "127.0.0.1" not in (out / "summary.md").read_text()
    assert "torch intra-op threads: 1" in (out / "server.log").read_text()  # the server's log, kept beside
    server_cpu = json.loads((out / "server_cpu.json").read_text())  # what the server cost, beside the summary's
    assert server_cpu["invocations"] == 1 and server_cpu["cpu_s"] > 0


def test_each_run_adds_its_servers_cpu_to_the_record(tmp_path):
    from slotvla_eval.main_job import record_server_cpu

    path = tmp_path / "server_cpu.json"
    record_server_cpu(path, os.getpid())  # a live process stands in for the server
    first = json.loads(path.read_text())
    sum(i * i for i in range(200_000))  # some CPU time between the two runs
    record_server_cpu(path, os.getpid())  # a resumed evaluation: its run is added
    second = json.loads(path.read_text())
    assert first["invocations"] == 1 and second["invocations"] == 2
    assert first["cpu_s"] > 0 and second["cpu_s"] > 2 * first["cpu_s"] - 0.1
    record_server_cpu(path, 2**22 + 12345)  # gone (or never was): nothing to add
    assert json.loads(path.read_text()) == second


# Stands in for `slotvla eval`: on SIGTERM it takes a moment to write its run record, then exits 143.
_EVALUATOR = """
import sys, time
from pathlib import Path
from slotvla_eval.termination import Terminated, sigterm_raises
out = Path(sys.argv[1])
try:
    with sigterm_raises():
        (out / "started").write_text("")
        time.sleep(60)
except Terminated as e:
    time.sleep(0.5)
    with open(out / "records", "a") as f:
        f.write("run record\\n")
    sys.exit(e.code)
"""


@pytest.mark.parametrize("whole_group", [True, False], ids=["timeout's group signal", "the main job alone"])
def test_a_main_job_stopped_by_sigterm_waits_for_the_evaluator_to_record_its_run(tmp_path, whole_group):
    child = [sys.executable, "-c", _EVALUATOR, str(tmp_path)]
    script = f"import sys; from slotvla_eval.main_job import run_evaluator; sys.exit(run_evaluator({child!r}))"
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True)
    give_up = time.monotonic() + 60
    while not (tmp_path / "started").exists():
        assert proc.poll() is None and time.monotonic() < give_up
        time.sleep(0.05)
    (os.killpg if whole_group else os.kill)(proc.pid, signal.SIGTERM)
    # the main job returned the evaluator's status once it had written its record, once
    assert proc.wait(timeout=30) == 143
    assert (tmp_path / "records").read_text() == "run record\n"


def test_an_evaluator_killed_before_its_handler_reports_the_shells_status():
    from slotvla_eval.main_job import run_evaluator

    killed = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGTERM)"]
    assert run_evaluator(killed) == 143  # as bash reports a child ended by SIGTERM, not Python's 241
    assert run_evaluator([sys.executable, "-c", "raise SystemExit(3)"]) == 3
