"""Every shell command in README.md runs as written: the cheap ones here, the rest listed in a checklist.

The README's ```bash blocks are read line by line (comments dropped, `\\` continuations joined). Each
command is either run by a test below, verbatim, or named in `docs/dev/readme_checklist.md` with how it
was checked; a command in neither fails the suite, and so does a checklist row for a command the README
no longer has.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CHECKLIST = ROOT / "docs" / "dev" / "readme_checklist.md"

# Commands the tests below run exactly as the README writes them.
INFO = "slotvla info --checkpoint checkpoints/slotvla-orc-tiny"
SERVE = "slotvla serve --checkpoint checkpoints/slotvla-orc-tiny --port 50051 --metrics-port 9090"
SCRIPTED_EVAL = (
    "slotvla eval --policy scripted --suite libero_object --tasks 1 --trials 1 --workers 1 --out results/expert"
)
RUN_HERE = {INFO, SERVE, SCRIPTED_EVAL}


def fenced_blocks(text: str, languages: tuple[str, ...]) -> list[str]:
    """The bodies of the ``` blocks whose info string is one of `languages`."""
    return [m.group(2) for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M) if m.group(1) in languages]


def shell_commands(text: str) -> list[str]:
    """One string per command of the shell blocks: comments dropped, continuation lines joined."""
    commands = []
    for block in fenced_blocks(text, ("bash", "sh", "shell", "console")):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            if line:
                commands.append(line)
    return commands


def checklist_commands() -> list[str]:
    """The commands in the first column of the checklist's table."""
    rows = re.findall(r"^\|\s*`([^`]+)`\s*\|", CHECKLIST.read_text(), re.M)
    return [r.strip() for r in rows]


def test_the_readme_has_shell_commands_to_check():
    commands = shell_commands(README.read_text())
    assert "python3 dev.py run" in commands and "python3 dev.py test" in commands, commands


def test_every_readme_command_is_run_here_or_listed_in_the_checklist():
    readme = shell_commands(README.read_text())
    unchecked = [c for c in readme if c not in RUN_HERE and c not in checklist_commands()]
    assert not unchecked, (
        f"README commands neither run by {Path(__file__).name} nor listed in {CHECKLIST.relative_to(ROOT)}: {unchecked}"
    )


def test_the_checklist_and_this_test_name_only_commands_the_readme_still_has():
    readme = set(shell_commands(README.read_text()))
    stale = sorted((set(checklist_commands()) | RUN_HERE) - readme)
    assert not stale, f"no longer in the README, drop them from the checklist or RUN_HERE: {stale}"


def run_shell(command: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", command], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_slotvla_info_on_the_default_checkpoint_runs_as_written():
    done = run_shell(INFO, ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    fields = dict(re.findall(r"^\s*(\w+): (.*)$", done.stdout, re.M))
    assert fields["variant"] == "orc" and fields["visual_tokens_per_step"] == "28", done.stdout


@pytest.mark.slow
def test_the_serve_command_and_the_python_client_block_run_as_written():
    """The README's `slotvla serve` line, then its Python block against it, then SIGTERM drains."""
    (python_block,) = fenced_blocks(README.read_text(), ("python",))
    server = subprocess.Popen(
        ["bash", "-c", "exec " + SERVE], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        probe = "from slotvla_client import PolicyClient; PolicyClient('localhost:50051', timeout_s=2.0).model_info()"
        deadline = time.monotonic() + 240
        while subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode != 0:
            assert server.poll() is None, f"slotvla serve exited {server.returncode}: {server.stdout.read()}"
            assert time.monotonic() < deadline, "slotvla serve did not answer on localhost:50051 within 240 s"
            time.sleep(2)
        client = subprocess.run(
            [sys.executable, "-c", python_block], cwd=ROOT, capture_output=True, text=True, timeout=120
        )
        assert client.returncode == 0, client.stderr
        printed = [re.fullmatch(r"(\d+) (\[.*\]) ([\d.]+) ms", line) for line in client.stdout.splitlines()]
        assert all(printed) and [int(m.group(1)) for m in printed] == [0, 1, 2], client.stdout
        assert all(len(json.loads(m.group(2))) == 7 for m in printed), client.stdout
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
    assert server.returncode == 0, server.stdout.read()


@pytest.mark.sim
def test_the_scripted_evaluation_runs_as_written(tmp_path):
    done = run_shell(SCRIPTED_EVAL, tmp_path, timeout=900)
    assert done.returncode == 0, done.stderr[-4000:]
    overall = json.loads((tmp_path / "results" / "expert" / "summary.json").read_text())["overall"]
    assert overall["episodes"] == 1 and overall["errors"] == 0, overall
