"""`dev.py` passes everything after `run` / `test` through, flags first included (README: `dev.py run --trials 20`)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def dev():
    spec = importlib.util.spec_from_file_location("dev_script", ROOT / "dev.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_flags_after_the_command_pass_through_in_order(dev):
    args = dev.parse(["run", "--trials", "20", "--suite", "libero_goal"])
    assert args.fn is dev.run_main and args.rest == ["--trials", "20", "--suite", "libero_goal"]
    args = dev.parse(["test", "-x", "tests/test_train.py", "-k", "resume"])
    assert args.fn is dev.run_tests and args.rest == ["-x", "tests/test_train.py", "-k", "resume"]
    assert dev.parse(["run"]).rest == []


def test_an_unknown_command_is_refused(dev, capsys):
    with pytest.raises(SystemExit):
        dev.parse(["deploy"])
    assert "invalid choice: 'deploy'" in capsys.readouterr().err
