"""The main job (`python3 dev.py run`): which checkpoint it serves, how its results name it, and a clear
error where there is none. The full job (a LIBERO evaluation) runs with `-m sim`."""

from __future__ import annotations

import json
import os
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
