"""The long-job scripts in pipelines/: they parse, call only commands and flags that exist, and the
ablation pipeline's skip, table and cost steps work on results folders laid out as it writes them."""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_eval_results import _ABLATED, _ablation_run

from slotvla.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "pipelines").glob("*.sh"))


def _logical_lines(text: str) -> list[str]:
    """The script's lines with `\\` continuations joined and comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", text)
    return [re.sub(r"(^|\s)#.*$", "", line) for line in joined.splitlines()]


def _arrays(lines: list[str]) -> dict[str, str]:
    """name -> text of each bash array the script defines (`name=(...)`, `local name=(...)`)."""
    return {m.group(1): m.group(2) for line in lines for m in re.finditer(r"\b(\w+)=\((.*?)\)(?:\s|$)", line)}


def _calls(script: Path, prefix: str) -> list[tuple[str, list[str]]]:
    """(text after `prefix`, the --flags it passes, arrays expanded) for each call of `prefix`."""
    text = script.read_text()
    lines = _logical_lines(text)
    arrays = _arrays(lines)
    functions = {m.group(1): m.group(2) for m in re.finditer(r"^(\w+)\(\) \{(.*?)^\}", text, re.S | re.M)}
    calls = []
    for line in lines:
        for segment in re.split(r"\|\||&&|;", line):  # a command starts a line or follows || && ;
            segment = re.sub(r"^\s*(local\s+)?\w+=\(", "", segment)  # or an array's words: run=(python3 ...)
            if not segment.strip().startswith(prefix):
                continue
            rest = segment.strip()[len(prefix):]
            for _ in range(3):  # arrays may name arrays
                rest = re.sub(r'"\$\{(\w+)\[@\]\}"', lambda a: arrays.get(a.group(1), ""), rest)
            # words a function prints into the call: $(flags_of "$ablation")
            rest = re.sub(r"\$\((\w+)[^)]*\)", lambda f: " ".join(_logical_lines(functions.get(f.group(1), ""))), rest)
            calls.append((rest, re.findall(r"(?<![\w-])--[a-z][a-z-]*", rest)))
    return calls


def _subcommand_flags(command: str) -> set[str]:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return {o for a in sub._actions for o in a.option_strings}


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_the_pipeline_script_parses(script):
    subprocess.run(["bash", "-n", str(script)], check=True)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_the_pipeline_calls_only_subcommands_and_flags_that_exist(script):
    calls = _calls(script, "slotvla ")
    assert calls, f"{script.name} calls no slotvla command"
    for rest, flags in calls:
        command = rest.split()[0]
        known = _subcommand_flags(command)
        assert set(flags) <= known, f"{script.name}: `slotvla {command}` has no {sorted(set(flags) - known)}"
        layout = re.search(r"--layout (\S+)", rest)
        if layout:
            build_parser(command).parse_args([command, "--layout", layout.group(1), "folder"])
    help_text = subprocess.run([sys.executable, "-m", "slotvla_eval.main_job", "--help"], capture_output=True,
                               text=True, check=True).stdout
    for _, flags in _calls(script, "python3 -m slotvla_eval.main_job"):
        assert flags and all(f in help_text for f in flags), f"{script.name}: main_job lacks one of {flags}"


def _pipeline(step: str, runs: Path, **env) -> subprocess.CompletedProcess:
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"  # this environment's slotvla
    return subprocess.run(["bash", str(ROOT / "pipelines" / "ablations.sh"), step], capture_output=True, text=True,
                          env={**os.environ, "PATH": path, "RUNS": str(runs), **env}, timeout=300)


def _lay_out(runs: Path, **kw) -> dict[str, Path]:
    """Each _ABLATED run's summary.json where the pipelines write it; {name: folder}."""
    folders = {}
    for i, name in enumerate(_ABLATED):
        variant, ablation = name.split("-")
        goal = runs / "libero_goal"
        folder = goal / f"eval-{variant}" if ablation == "main" else goal / "ablations" / f"eval-{variant}-{ablation}"
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps(_ablation_run(name, i + 1, 0.1, **kw)))
        folders[name] = folder
    return folders


def test_the_ablation_pipeline_tables_and_costs_the_folders_it_evaluates_into(tmp_path):
    folders = _lay_out(tmp_path, cpu_s=1800.0)
    done = _pipeline("table", tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("## ") == 3 and "| ORC 8 tokens (ours) |" in done.stdout
    for folder in folders.values():
        assert f"({folder})" in done.stdout  # every run is in a footer, by its folder
    cost = _pipeline("cost", tmp_path)
    assert cost.returncode == 0, cost.stderr
    assert "| ablations | evaluate (eval-orc-kept8) | 0.50 |" in cost.stdout
    assert "Total: 3.00 CPU hours." in cost.stdout  # six ablation runs (the main ones are the main table's)
    (folders["orc-kept8"] / "summary.json").unlink()
    missing = _pipeline("table", tmp_path)
    assert missing.returncode == 2 and "eval-orc-kept8/summary.json does not exist" in missing.stderr


def test_the_ablation_pipeline_skips_finished_evaluations_and_runs_the_rest(tmp_path):
    folders = _lay_out(tmp_path, n_tasks=10, trials=2)
    assert _pipeline("eval", tmp_path, TRIALS="2").returncode == 0  # every folder complete: nothing to run
    (folders["oc-nocarry"] / "summary.json").write_text(json.dumps(_ablation_run("oc-nocarry", 1, 0.1, n_tasks=10,
                                                                                 trials=1)))
    rest = _pipeline("eval", tmp_path, TRIALS="2")  # 1 trial of 2 per task: evaluated again, here without a model
    assert rest.returncode != 0 and "ablations/oc-nocarry: no model.safetensors there" in rest.stderr


def test_the_ablation_pipeline_trains_nothing_on_l_goal_data_cut_short(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    main = runs / "libero_goal"
    (main / "s1").mkdir(parents=True)
    s1 = {"stage": 1, "finished": True, "data": f"{data}/libero_plus", "steps": 6000, "batch_size": 8, "window": 4,
          "lr": 3e-4}  # fmt: skip
    (main / "s1" / "training.json").write_text(json.dumps({"runs": [s1]}))
    (main / "s1" / "config.json").write_text(json.dumps({"num_slots": 16, "num_relation_queries": 16}))
    _annotated(data / "libero_plus", {"demo_0": True, "demo_1": False})  # this clone's annotation stopped early
    _record(main / "annotate.json", 20)
    cut = _pipeline("train", runs)
    assert cut.returncode == 4 and not (main / "ablations" / "s1-nocarry").exists()
    assert "the L-Goal data is not finished" in cut.stderr and "holds 10 annotated frames of the 20" in cut.stderr
    assert f"{main}/annotate.json" in cut.stderr


def test_the_ablation_pipeline_needs_the_main_tables_l_goal_models_first(tmp_path):
    done = _pipeline("train", tmp_path)
    assert done.returncode != 0
    assert "no finished stage-1 run; train the main table's L-Goal models first" in done.stderr
    assert shlex.quote(str(tmp_path / "libero_goal" / "s1")) in done.stderr or str(tmp_path) in done.stderr


def test_a_checkpoint_trained_on_other_data_stops_the_pipeline_instead_of_being_skipped(tmp_path):
    ckpt = tmp_path / "orc"
    ckpt.mkdir()
    (ckpt / "training.json").write_text(json.dumps({"runs": [{"stage": 2, "finished": True, "data": "clean"}]}))

    def finished_on(data: str) -> subprocess.CompletedProcess:
        script = f'set -euo pipefail; source pipelines/lib/checkpoints.sh; finished_on {ckpt} 2 "{data}" || echo train'
        return subprocess.run(["bash", "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=60)

    same = finished_on("clean")
    assert same.returncode == 0 and "train" not in same.stdout  # finished on this data: skipped
    other = finished_on("clean,noisy")
    assert other.returncode == 3 and "train" not in other.stdout
    assert "--data clean," in other.stderr and "move the checkpoint away" in other.stderr
    (ckpt / "training.json").write_text(json.dumps({"runs": [{"stage": 2, "finished": False, "data": "clean"}]}))
    assert finished_on("clean,noisy").stdout.strip() == "train"  # unfinished: trained (resumed)


def test_a_stage_2_checkpoint_on_a_stage_1_trained_again_since_stops_the_pipeline(tmp_path):
    from slotvla.checkpoint import file_digest

    s1, orc = tmp_path / "s1", tmp_path / "orc"
    s1.mkdir()
    orc.mkdir()
    (s1 / "model.safetensors").write_bytes(b"stage 1")
    run = {"stage": 2, "finished": True, "data": "clean", "init": str(s1),
           "init_digest": file_digest(s1 / "model.safetensors")}  # fmt: skip
    (orc / "training.json").write_text(json.dumps({"runs": [run]}))

    def finished_on() -> subprocess.CompletedProcess:
        script = f"set -euo pipefail; source pipelines/lib/checkpoints.sh; finished_on {orc} 2 clean || echo train"
        path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"  # python3 with slotvla
        return subprocess.run(["bash", "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=60,
                              env={**os.environ, "PATH": path})  # fmt: skip

    assert finished_on().returncode == 0  # built on the stage 1 that is there: skipped
    (s1 / "model.safetensors").write_bytes(b"stage 1, trained again")
    again = finished_on()
    assert again.returncode == 3 and "train" not in again.stdout  # not skipped into the table, not retrained
    assert f"trained from {s1} holding weights {run['init_digest']}" in again.stderr
    (s1 / "model.safetensors").unlink()
    assert finished_on().returncode == 3
    del run["init_digest"]  # a record from before runs kept the digest is taken as it is
    (orc / "training.json").write_text(json.dumps({"runs": [run]}))
    assert finished_on().returncode == 0


def test_a_checkpoint_trained_with_another_budget_stops_the_pipeline_instead_of_being_skipped(tmp_path):
    ckpt = tmp_path / "oc"
    ckpt.mkdir()
    run = {"stage": 2, "finished": True, "data": "clean", "steps": 8000, "batch_size": 8, "window": 4}
    (ckpt / "training.json").write_text(json.dumps({"runs": [run]}))

    def finished_on(steps: int | str, batch: int, window: int) -> subprocess.CompletedProcess:
        script = (f"set -euo pipefail; source pipelines/lib/checkpoints.sh; "
                  f"finished_on {ckpt} 2 clean {steps} {batch} {window} || echo train")
        return subprocess.run(["bash", "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=60)

    same = finished_on(8000, 8, 4)
    assert same.returncode == 0 and "train" not in same.stdout  # this budget: skipped
    for budget in ((16000, 8, 4), (8000, 16, 4), (8000, 8, 2)):
        other = finished_on(*budget)
        assert other.returncode == 3 and "train" not in other.stdout, budget
        assert "trained for 8000 steps of batch 8 x window 4" in other.stderr
        assert f"trains stage 2 for {budget[0]} steps of batch {budget[1]} x window {budget[2]}" in other.stderr
    broken = finished_on("8k", 8, 4)  # a record query that fails stops the pipeline, it does not train
    assert broken.returncode not in (0, 3) and "train" not in broken.stdout
    assert "expected integers" in broken.stderr


def _annotated(root: Path, demos: dict[str, bool], frames: int = 10) -> None:
    """A LIBERO+ file of one libero_object task with these demos (name -> written to the end)."""
    path = root / "libero_object" / "pick_up_the_box.hdf5"
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "a") as f:
        for name, complete in demos.items():
            f.create_group(f"data/{name}").attrs.update(complete=complete, cpu_s=1.0, frames=frames)


def _record(path: Path, recorded_frames: int) -> None:
    """The --json of an annotation run that finished with `recorded_frames` in its one task's file."""
    task = {"task": "pick_up_the_box", "suite": "libero_object", "demos": 2, "frames": recorded_frames}
    path.write_text(json.dumps({"recorded_frames": recorded_frames, "tasks": [task]}))


def _main_table(step: str, runs: Path, data: Path, **env) -> subprocess.CompletedProcess:
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"  # this environment's python3
    env = {**os.environ, "PATH": path, "RUNS": str(runs), "DATA": str(data), "SUITES": "libero_object", **env}
    return subprocess.run(["bash", str(ROOT / "pipelines" / "main_table.sh"), step], capture_output=True,
                          text=True, env=env, timeout=120)  # fmt: skip


def test_the_main_table_trains_no_checkpoint_whose_data_was_cut_short(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    suite = runs / "libero_object"
    suite.mkdir(parents=True)
    # the records are in git, the data is not: a clone whose own annotation stopped early has the
    # record and part of the frames
    _annotated(data / "libero_plus", {"demo_0": True, "demo_1": False})
    _record(suite / "annotate.json", 20)
    cut = _main_table("train", runs, data)
    assert cut.returncode == 4 and "stage 1" not in cut.stderr
    assert "holds 10 annotated frames of the 20" in cut.stderr and "annotate.json" in cut.stderr

    # stage 1 reads the clean demos alone, so it trains once they are whole (here it has: its record),
    # while the noisy demos' run has not written its record; the stage-2 checkpoints wait for it
    with h5py.File(data / "libero_plus" / "libero_object" / "pick_up_the_box.hdf5", "a") as f:
        f["data/demo_1"].attrs["complete"] = True
    (suite / "s1").mkdir()
    s1 = {"stage": 1, "data": f"{data}/libero_plus", "steps": 6000, "batch_size": 8, "window": 4, "finished": True}
    (suite / "s1" / "training.json").write_text(json.dumps({"runs": [s1]}))
    cut = _main_table("train", runs, data)
    assert cut.returncode == 4 and "stage 2" not in cut.stderr and not (suite / "orc").exists()
    assert "libero_object's data is not finished" in cut.stderr and "annotate_noise.json" in cut.stderr
    assert "annotate.json " not in cut.stderr  # the clean demos' data is whole

    _annotated(data / "libero_plus_noise", {"demo_0": True, "demo_1": False})
    _record(suite / "annotate_noise.json", 20)
    cut = _main_table("train", runs, data)
    assert cut.returncode == 4 and "holds 10 annotated frames of the 20" in cut.stderr


def test_the_main_tables_stage_1_reads_the_clean_demos_alone(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    (runs / "libero_object" / "s1").mkdir(parents=True)
    for root, record in (("libero_plus", "annotate.json"), ("libero_plus_noise", "annotate_noise.json")):
        _annotated(data / root, {"demo_0": True})
        _record(runs / "libero_object" / record, 10)
    both = f"{data}/libero_plus,{data}/libero_plus_noise"
    s1 = {"runs": [{"stage": 1, "finished": True, "data": both}]}  # a stage 1 on clean and noisy demos
    (runs / "libero_object" / "s1" / "training.json").write_text(json.dumps(s1))
    done = _main_table("train", runs, data)
    assert done.returncode == 3 and "move the checkpoint away" in done.stderr  # not skipped into the table


def test_a_checkpoints_card_gets_its_own_evaluation_and_refuses_another(tmp_path):
    from slotvla.checkpoint import file_digest
    from slotvla.train.card import EVAL_MARKER

    ckpt, run = tmp_path / "orc", tmp_path / "eval-orc"
    ckpt.mkdir()
    run.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights")
    (ckpt / "README.md").write_text(f"# card\n\n{EVAL_MARKER}\n\n## Evaluation\n\nNot evaluated yet.\n")
    summary = _ablation_run("orc-main", successes=3, gmacs=0.1)
    summary["policy"]["checkpoint_digest"] = file_digest(ckpt / "model.safetensors")
    (run / "summary.json").write_text(json.dumps(summary))

    def card_evaluation() -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "pipelines/lib/card_evaluation.py", str(ckpt), str(run),
                               "python3 -m slotvla_eval.main_job --trials 4"], capture_output=True, text=True,
                              cwd=ROOT, timeout=120)  # fmt: skip

    assert card_evaluation().returncode == 0
    card = (ckpt / "README.md").read_text()
    assert card.startswith(f"# card\n\n{EVAL_MARKER}") and "Not evaluated yet" not in card
    assert "python3 -m slotvla_eval.main_job --trials 4" in card and "| **Average** | 0.38 |" in card
    assert card.count("## Evaluation") == 1  # written again, not appended
    assert card_evaluation().returncode == 0 and (ckpt / "README.md").read_text() == card

    (ckpt / "model.safetensors").write_bytes(b"retrained")  # the folder now holds other weights
    other = card_evaluation()
    assert other.returncode != 0 and "evaluate it again" in other.stderr
    assert (ckpt / "README.md").read_text() == card


def test_the_main_tables_cost_adds_up_the_cpu_time_of_every_record(tmp_path):
    runs = tmp_path / "runs"
    suite = runs / "libero_object"
    (suite / "orc").mkdir(parents=True)
    (suite / "eval-orc").mkdir()
    (suite / "annotate.json").write_text(json.dumps({"recorded_cpu_s": 3600.0}))
    s1_copy = {"stage": 1, "cpu_s": 99999.0, "finished": True}  # stage 1's record, copied into the stage-2 card
    (suite / "orc" / "training.json").write_text(json.dumps(
        {"runs": [s1_copy, {"stage": 2, "cpu_s": 1800.0, "finished": False}]}))  # fmt: skip
    summary = {"overall": {"cpu_s": 5400.0, "episodes": 100}, "planned_episodes": 200}
    (suite / "eval-orc" / "summary.json").write_text(json.dumps(summary))
    (suite / "eval-orc" / "server_cpu.json").write_text(json.dumps({"cpu_s": 1800.0, "invocations": 2}))
    done = _main_table("cost", runs, tmp_path / "data")
    assert done.returncode == 0, done.stderr
    assert "| libero_object | annotation | 1.00 |" in done.stdout
    assert "| libero_object | train orc (stage 2) | 0.50 |" in done.stdout and "part-done" in done.stdout
    assert "| libero_object | evaluate (eval-orc) | 2.00 |" in done.stdout and "100 of 200 episodes" in done.stdout
    assert "Total: 3.50 CPU hours." in done.stdout  # stage 1's copied record is not counted again


def _status(runs: Path, data: Path) -> dict[str, str]:
    """`main_table.sh status` -> {item: what it says}; it must exit 0 and leave every file as it was."""
    before = sorted((p, p.stat().st_mtime_ns) for p in (runs.parent).rglob("*"))
    done = _main_table("status", runs, data)
    assert done.returncode == 0, done.stderr
    assert sorted((p, p.stat().st_mtime_ns) for p in (runs.parent).rglob("*")) == before  # it runs nothing
    return dict(line.strip().split(": ", 1) for line in done.stdout.splitlines() if ": " in line)


def _episode(task: str, trial: int, success: bool, error: str | None = None, attempt: int = 0) -> str:
    return json.dumps({"task": task, "trial": trial, "success": success, "error": error, "attempt": attempt}) + "\n"


def test_the_main_tables_status_says_what_is_done_and_what_each_step_would_do_next(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    suite = runs / "libero_object"
    for name in ("s1", "orc", "oc", "dense", "eval-orc"):
        (suite / name).mkdir(parents=True)
    _annotated(data / "libero_plus", {"demo_0": True, "demo_1": True})
    _record(suite / "annotate.json", 20)  # the clean data is whole
    _annotated(data / "libero_plus_noise", {"demo_0": True, "demo_1": False})
    _record(suite / "annotate_noise.json", 20)  # the noisy data was cut short on this clone
    budget = {"batch_size": 8, "window": 4, "finished": True}
    s1 = {"stage": 1, "data": f"{data}/libero_plus", "steps": 6000, **budget}
    both = f"{data}/libero_plus,{data}/libero_plus_noise"
    (suite / "s1" / "training.json").write_text(json.dumps({"runs": [s1]}))
    for name, steps in (("orc", 16000), ("oc", 8000)):  # the OC was trained for another budget
        stage2 = {"stage": 2, "data": both, "steps": steps, **budget}
        (suite / name / "training.json").write_text(json.dumps({"runs": [s1, stage2]}))
        (suite / name / "model.safetensors").write_bytes(b"weights")
    (suite / "dense" / "train_state_stage2").mkdir()  # a part-done dense run
    (suite / "eval-orc" / "summary.json").write_text(json.dumps({"per_task": [{}, {}]}))  # 2 tasks planned
    # task a: 20 trials, one a success; task b: 19 finished and one error with a retry left
    log = [_episode("a", t, t == 0) for t in range(20)] + [_episode("b", t, False) for t in range(19)]
    log.append(_episode("b", 19, False, error="env raised", attempt=0))
    (suite / "eval-orc" / "episodes.jsonl").write_text("".join(log))

    lines = _status(runs, data)
    assert lines["clean data"] == "done"
    noisy = lines["noisy data"]
    assert noisy.startswith("to make by 'data'") and "holds 10 annotated frames of the 20" in noisy
    assert lines["s1"] == "trained" and lines["orc"] == "trained"
    assert lines["oc"].startswith("stops 'train'") and "8000 steps" in lines["oc"]  # another budget: not skipped
    # nothing trains before the data is made (train() checks the data first)
    assert lines["dense"] == "to train by 'train' once the data is made, resuming its saved state"
    # counted from episodes.jsonl as eval resumes it: the error with a retry left is still to run
    assert lines["eval-orc"] == "to finish by 'eval': 39 of 40 episodes, 0 errors, success 0.026"
    assert lines["eval-oc"] == "to evaluate by 'eval'"
    assert lines["eval-dense"] == "to evaluate once dense is trained ('eval' stops at it)"

    with h5py.File(data / "libero_plus_noise" / "libero_object" / "pick_up_the_box.hdf5", "a") as f:
        f["data/demo_1"].attrs["complete"] = True  # the noisy data finished
    (suite / "eval-orc" / "episodes.jsonl").write_text("".join(log[:-1]) + _episode("b", 19, False, "env raised", 1))
    (suite / "oc" / "training.json").write_text("{not json")
    lines = _status(runs, data)
    assert lines["noisy data"] == "done" and lines["dense"] == "to train by 'train', resuming its saved state"
    assert lines["eval-orc"] == "done: 40 of 40 episodes, 1 errors, success 0.026"  # its retry was used up
    assert lines["oc"].startswith("stops 'train': ") and "\n" not in lines["oc"]  # one line, the script goes on


def test_the_main_tables_stage_1_waits_for_the_clean_demos_alone(tmp_path):
    runs, data = tmp_path / "runs", tmp_path / "data"
    (runs / "libero_object").mkdir(parents=True)
    _annotated(data / "libero_plus", {"demo_0": True, "demo_1": True})
    _record(runs / "libero_object" / "annotate.json", 20)  # the clean data is whole; the noisy is not made
    lines = _status(runs, data)
    assert lines["clean data"] == "done" and lines["noisy data"].startswith("to make by 'data'")
    assert lines["s1"] == "to train by 'train'"  # it reads the clean demos alone
    for name in ("orc", "oc", "dense"):
        assert lines[name] == "to train by 'train' once the data is made"


def _finished_evaluation(runs: Path, variant: str, trials: int) -> Path:
    """A checkpoint `variant` of libero_object with a card, and its evaluation folder with every episode
    of 2 tasks x `trials` finished, summarised as of the checkpoint's weights."""
    from slotvla.checkpoint import file_digest
    from slotvla.train.card import EVAL_MARKER

    ckpt, run = runs / "libero_object" / variant, runs / "libero_object" / f"eval-{variant}"
    ckpt.mkdir(parents=True)
    run.mkdir()
    (ckpt / "model.safetensors").write_bytes(f"{variant} weights".encode())
    (ckpt / "README.md").write_text(f"# card\n\n{EVAL_MARKER}\n\n## Evaluation\n\nNot evaluated yet.\n")
    summary = _ablation_run(f"{variant}-main", successes=1, gmacs=0.1, trials=trials)
    summary["policy"]["checkpoint_digest"] = file_digest(ckpt / "model.safetensors")
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "episodes.jsonl").write_text("".join(_episode(t, i, False) for t in "ab" for i in range(trials)))
    (run / "server.log").write_text("the run's own server log\n")
    return run


def test_the_main_table_serves_no_finished_evaluation_again(tmp_path):
    runs = tmp_path / "runs"
    folders = {v: _finished_evaluation(runs, v, trials=2) for v in ("orc", "oc")}
    done = _main_table("eval", runs, tmp_path / "data", TRIALS="2")
    # ORC and OC were passed over (a server would have rewritten their logs), their cards written from
    # their summaries; the untrained dense stops `eval` as before
    for variant, run in folders.items():
        assert f"{run}: every episode done with these weights; not served again" in done.stdout
        assert (run / "server.log").read_text() == "the run's own server log\n"
        assert "Not evaluated yet" not in (runs / "libero_object" / variant / "README.md").read_text()
    assert done.returncode == 2 and "libero_object/dense: no model.safetensors there" in done.stderr


def test_an_evaluation_is_finished_only_when_every_episode_is_and_of_the_same_weights(tmp_path):
    run = _finished_evaluation(tmp_path, "orc", trials=2)
    ckpt = tmp_path / "libero_object" / "orc"

    def finished(trials: int = 2) -> bool:
        done = subprocess.run([sys.executable, "pipelines/lib/eval_record.py", "--finished", str(run), str(trials),
                               str(ckpt)], capture_output=True, text=True, cwd=ROOT, timeout=120)  # fmt: skip
        assert done.returncode in (0, 1), done.stderr
        return done.returncode == 0

    assert finished()
    assert not finished(trials=3)  # a third trial per task is planned and not run
    summary = json.loads((run / "summary.json").read_text())
    stale = _ablation_run("orc-main", successes=1, gmacs=0.1, trials=1) | {"policy": summary["policy"]}
    (run / "summary.json").write_text(json.dumps(stale))
    assert not finished()  # the log is whole but the summary is of an earlier, shorter run: resumed
    (run / "summary.json").write_text(json.dumps(summary))
    log = (run / "episodes.jsonl").read_text().splitlines(keepends=True)
    (run / "episodes.jsonl").write_text("".join(log[:-1]) + _episode("b", 1, False, "env raised", 0))
    assert not finished()  # its last episode failed with a retry left: `eval` would run it again
    (run / "episodes.jsonl").write_text("".join(log))
    (ckpt / "model.safetensors").write_bytes(b"retrained")
    assert not finished()  # other weights than the summary's: evaluated again, where `eval` says so
    (ckpt / "model.safetensors").unlink()
    assert not finished()


def test_the_main_tables_statistics_keep_the_suites_whose_data_is_elsewhere(tmp_path):
    from slotvla.data.stats import read_stats_file, suite_stats

    record, root = tmp_path / "libero_plus_stats.json", tmp_path / "libero_plus"
    task = "pick_up_the_ketchup_and_place_it_in_the_basket"  # a real task: its BDDL file gives the layout
    (root / "libero_object").mkdir(parents=True)
    with h5py.File(root / "libero_object" / f"{task}.hdf5", "w") as f:
        f.attrs.update(suite="libero_object", task_name=task, objects=json.dumps(["ketchup_1", "basket_1", "robot"]),
                       relevant=json.dumps([True, True, True]))  # fmt: skip
        f.create_dataset("data/demo_0/box_valid", data=np.ones((1, 3), bool))  # one frame, 3 boxes
        f["data/demo_0"].attrs["complete"] = True
    earlier = {"libero_goal": {**suite_stats(root)["libero_object"], "frames": 7}}  # made on another machine
    record.write_text(json.dumps(earlier))

    def stats_record(*suites: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "pipelines/lib/stats_record.py", str(record), str(root), *suites],
                              capture_output=True, text=True, cwd=ROOT, timeout=120)  # fmt: skip

    assert stats_record("libero_object").returncode == 0
    stats = read_stats_file(record)
    assert list(stats) == ["libero_object", "libero_goal"]  # the paper's column order
    assert stats["libero_goal"] == earlier["libero_goal"] and stats["libero_object"]["frames"] == 1
    missing = stats_record("libero_spatial")  # nothing of it here: the record is left as it was
    assert missing.returncode == 1 and "no complete LIBERO+ demo of libero_spatial" in missing.stderr
    assert read_stats_file(record) == stats
