"""A long job's `--json FILE` summary: a re-run that finds the work done keeps the record that has the figures."""

from __future__ import annotations

import json

from slotvla.run_record import write_run_summary


def test_a_run_that_did_work_writes_its_summary(tmp_path):
    dest = tmp_path / "demos.json"
    dest.write_text(json.dumps({"new_demos": 3}) + "\n")
    write_run_summary(str(dest), {"new_demos": 5}, did_work=True)
    assert json.loads(dest.read_text()) == {"new_demos": 5}


def test_a_run_with_nothing_to_do_keeps_the_earlier_record(tmp_path, capsys):
    dest = tmp_path / "demos.json"
    dest.write_text(json.dumps({"new_demos": 394, "cpu_s": 907.6}) + "\n")
    write_run_summary(str(dest), {"new_demos": 0, "cpu_s": 0.4}, did_work=False)
    assert json.loads(dest.read_text()) == {"new_demos": 394, "cpu_s": 907.6}
    assert str(dest) in capsys.readouterr().err


def test_a_first_run_with_nothing_to_do_still_leaves_a_record(tmp_path, capsys):
    dest = tmp_path / "annotate.json"
    write_run_summary(str(dest), {"frames": 0}, did_work=False)
    assert json.loads(dest.read_text()) == {"frames": 0}
    write_run_summary("-", {"frames": 0}, did_work=False)  # stdout is never withheld
    assert json.loads(capsys.readouterr().out) == {"frames": 0}
