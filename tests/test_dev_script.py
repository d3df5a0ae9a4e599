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


def test_an_install_step_prints_one_line_and_keeps_its_output_in_the_log(dev, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(dev, "INSTALL_LOG", tmp_path / "install.log")
    dev.install_step("saying hello", "python3", "-c", "print('hello from pip')")
    assert capsys.readouterr().out.startswith("+ saying hello ... done in ")
    assert "hello from pip" in (tmp_path / "install.log").read_text()
    with pytest.raises(SystemExit) as failed:
        dev.install_step("failing", "python3", "-c", "import sys; print('the reason'); sys.exit(3)")
    assert failed.value.code == 3
    err = capsys.readouterr().err
    assert "the reason" in err and "failing failed (exit 3)" in err
