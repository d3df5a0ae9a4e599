"""Episode log (atomic appends, torn tails, resume state), summary layout, and the scheduler's retries."""

from __future__ import annotations

import json
import re

import pytest
from slotvla_eval.jobs import error_record, plan_jobs
from slotvla_eval.results import EpisodeLog
from slotvla_eval.scheduler import RunAborted, Scheduler
from slotvla_eval.summary import build_summary, summary_markdown

from slotvla.libero.env import TaskSpec


def _task(i: int, name: str) -> TaskSpec:
    return TaskSpec("libero_goal", i, name, name.replace("_", " "), f"{name}.bddl", "libero_goal")


def _record(task: str, trial: int, success: bool, error: str | None = None, attempt: int = 0, steps: int = 50):
    return {"suite": "libero_goal", "task": task, "task_num": 1, "trial": trial, "seed": trial, "attempt": attempt,
            "success": success, "steps": steps, "env_steps": steps + 10, "error": error, "restarted": 0,
            "wall_s": 2.0,
            "visual_tokens_per_step": 20.0, "latency_steps_ms": [1.0] * steps, "worker": 0}


def test_log_trims_torn_tail_and_resumes(tmp_path):
    log = EpisodeLog(tmp_path)
    log.append(_record("a", 0, True))
    log.append(_record("a", 1, False, error="env raised: boom"))  # has its retry left
    log.append(_record("a", 2, False, error="env raised: boom", attempt=1))  # retry also erred: final
    with open(tmp_path / "episodes.jsonl", "ab") as f:
        f.write(b'{"suite": "libero_goal", "task": "a", "tri')  # a writer killed mid-line
    log = EpisodeLog(tmp_path)
    assert (tmp_path / "episodes.jsonl").read_bytes().endswith(b"\n")
    done, attempts = log.state()
    assert done == {("a", 0), ("a", 2)}
    assert attempts == {("a", 1): 1}
    log.append(_record("a", 3, True))
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["trial"] for x in lines] == [0, 1, 2, 3]


def test_log_refuses_another_runs_folder(tmp_path):
    log = EpisodeLog(tmp_path)
    log.check_run({"suite": "libero_goal", "seed": 0})
    log.append(_record("a", 0, True))
    with pytest.raises(ValueError, match="seed"):
        EpisodeLog(tmp_path).check_run({"suite": "libero_goal", "seed": 1})


def test_summary_in_table_order_with_tokens():
    tasks = [{"task_num": 1, "task": "a", "instruction": "do a"}, {"task_num": 2, "task": "b", "instruction": "do b"}]
    finals = [_record("a", 0, True), _record("a", 1, False), _record("b", 0, True),
              _record("b", 1, False, error="worker crashed", attempt=1, steps=0)]
    s = build_summary("libero_goal", tasks, finals, [{"eval_s": 10.0, "env_steps": 230}],
                      {"label": "orc"}, planned=4)
    o = s["overall"]
    assert (o["episodes"], o["successes"], o["errors"]) == (4, 2, 1)
    assert o["success_rate"] == pytest.approx(2 / 3, abs=1e-4)  # over the episodes that did not err
    assert o["env_steps_per_s"] == pytest.approx(23.0)
    assert o["visual_tokens_per_step"] == 20.0
    assert list(s["per_task"]) == ["a", "b"] and s["per_task"]["a"]["success_rate"] == 0.5
    md = summary_markdown(s).splitlines()
    rows = [x for x in md if x.startswith("| **") or x.startswith("| Task")]
    assert rows == ["| **Average** | 0.67 |", "| **No. Token** | 20 |", "| Task 1 | 0.50 |", "| Task 2 | 1.00 |"]


def test_summary_adds_up_cpu_seconds_only_when_every_invocation_recorded_them():
    tasks = [{"task_num": 1, "task": "a", "instruction": "do a"}]
    finals = [_record("a", 0, True)]

    def summary(runs):
        return build_summary("libero_goal", tasks, finals, runs, {"label": "orc"}, planned=1)

    first = {"eval_s": 10.0, "env_steps": 9, "cpu_s": 3600.0}
    both = summary([first, {"eval_s": 5.0, "env_steps": 3, "cpu_s": 1800.0}])
    assert both["overall"]["cpu_s"] == 5400.0
    assert "(1.50 CPU hours: the evaluator and its workers)" in summary_markdown(both)
    # a Ray invocation (None) or one written before runs recorded it (absent): the total is unknown
    for other in ({"eval_s": 5.0, "env_steps": 3, "cpu_s": None}, {"eval_s": 5.0, "env_steps": 3}):
        mixed = summary([first, other])
        assert mixed["overall"]["cpu_s"] is None and "CPU hours" not in summary_markdown(mixed)


class _ScriptedWorker:
    """A stand-in worker process for the scheduler: answers jobs at once, erring or dying on cue."""

    def __init__(self, wid, fail_keys, die_on, log):
        self.wid, self.fail_keys, self.die_on, self.log = wid, fail_keys, die_on, log
        self.outbox, self._dead = [{"type": "ready", "policy": {"label": "fake"}}], None

    def send(self, msg):
        job = msg["job"]
        key = (job["task"]["name"], job["trial"], job["attempt"])
        if self._dead:
            return  # a dead process reads nothing
        self.log.append((self.wid, key))
        if key in self.die_on:
            self._dead = "exit code -9"
            return
        rec = _record(job["task"]["name"], job["trial"], True)
        rec.update(attempt=job["attempt"], worker=self.wid, error="env raised: x" if key in self.fail_keys else None)
        self.outbox.append({"type": "result", "record": rec})

    def poll(self):
        out, self.outbox = self.outbox, []  # what it wrote before dying is still read
        return out

    def dead(self):
        return self._dead

    def stop(self):
        pass


def test_scheduler_retries_errors_once_and_replaces_dead_workers():
    tasks = [_task(0, "a"), _task(1, "b")]
    jobs = plan_jobs(tasks, [1, 2], trials=3, base_seed=0)
    fail = {("a", 0, 0), ("b", 1, 0), ("b", 1, 1)}  # b/1 fails on its retry too
    die = {("a", 2, 0)}
    sent, seen = [], []
    sched = Scheduler(lambda wid: _ScriptedWorker(wid, fail, die, sent), 2, 2, jobs,
                      lambda rec, final: seen.append((rec["task"], rec["trial"], rec["attempt"], rec["error"], final)))
    sched.run()
    finals = {(t, i): (a, e) for t, i, a, e, f in seen if f}
    assert len(finals) == 6
    assert finals[("a", 0)] == (1, None)  # retried, then fine
    assert finals[("b", 1)][0] == 1 and finals[("b", 1)][1] is not None  # erred twice: final error
    assert finals[("a", 2)] == (1, None)
    crash = [s for s in seen if s[:2] == ("a", 2) and not s[4]]
    assert crash and crash[0][3].startswith("worker crashed: exit code -9")
    assert max(w for w, _ in sent) == 2  # a third worker replaced the dead one


def test_scheduler_aborts_when_policy_cannot_start():
    class NoPolicy(_ScriptedWorker):
        def __init__(self, *a):
            super().__init__(*a)
            self.outbox = [{"type": "fatal", "error": "policy could not start: UNAVAILABLE"}]

    jobs = plan_jobs([_task(0, "a")], [1], trials=2, base_seed=0)
    with pytest.raises(RunAborted, match="policy could not start"):
        Scheduler(lambda wid: NoPolicy(wid, set(), set(), []), 1, 2, jobs, lambda r, f: None).run()


def test_error_record_has_every_key_of_a_finished_one():
    job = plan_jobs([_task(0, "a")], [1], trials=1, base_seed=0)[0]
    rec = error_record(job, "env creation failed: x", 3)
    assert rec["error"] == "env creation failed: x" and rec["success"] is False and rec["worker"] == 3


def test_comparison_table_puts_runs_side_by_side_and_refuses_mismatches(tmp_path):
    from slotvla_eval.summary import comparison_markdown

    from slotvla.cli import main

    tasks = [{"task_num": 1, "task": "a", "instruction": "do a"}, {"task_num": 2, "task": "b", "instruction": "do b"}]
    runs = [{"eval_s": 10.0, "env_steps": 230}]
    orc = build_summary("libero_goal", tasks, [_record("a", 0, True), _record("a", 1, True), _record("b", 0, False),
                                               _record("b", 1, True)], runs, {"label": "orc"}, planned=4)
    oc = build_summary("libero_goal", tasks, [_record("a", 0, False), _record("b", 0, True)], runs,
                       {"label": "oc"}, planned=4)
    rows = [x for x in comparison_markdown([orc, oc]).splitlines() if x.startswith("| ")]
    assert rows[0] == "|  | orc | oc (incomplete) |"
    assert rows[1:] == ["| **Average** | 0.75 | 0.50 |", "| **No. Token** | 20 | 20 |",
                        "| Task 1 | 1.00 | 0.00 |", "| Task 2 | 0.50 | 1.00 |"]
    other = build_summary("libero_object", tasks, [_record("a", 0, True)], runs, {"label": "x"}, planned=1)
    with pytest.raises(ValueError, match="different suites"):
        comparison_markdown([orc, other])
    with pytest.raises(ValueError, match="one label per run"):
        comparison_markdown([orc, oc], ["only one"])
    # the command reads the folders `slotvla eval --out` writes
    for name, s in (("orc", orc), ("oc", oc)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(s))
    assert main(["eval-table", str(tmp_path / "orc"), str(tmp_path / "oc"), "--labels", "ORC,OC"]) == 0
    assert main(["eval-table", str(tmp_path / "missing")]) == 2


def test_comparison_table_of_a_trial_range_is_recomputed_from_the_episode_log(tmp_path, capsys):
    from slotvla.cli import main

    tasks = [{"task_num": 1, "task": "a", "instruction": "do a"}, {"task_num": 2, "task": "b", "instruction": "do b"}]
    records = [_record("a", 0, True), _record("a", 1, True), _record("a", 2, False), _record("a", 3, False),
               _record("b", 0, False), _record("b", 1, False), _record("b", 2, True), _record("b", 3, True)]
    log = EpisodeLog(tmp_path / "run")
    for r in records:
        log.append(r)
    whole = build_summary("libero_goal", tasks, records, [{"eval_s": 1.0, "env_steps": 9}], {"label": "orc"}, 8)
    (tmp_path / "run" / "summary.json").write_text(json.dumps(whole))
    assert main(["eval-table", str(tmp_path / "run"), "--trials", "2:4"]) == 0
    rows = [x for x in capsys.readouterr().out.splitlines() if x.startswith("| ")]
    # trials 2-3 only: task a failed both, task b succeeded both (over all four trials each is 0.50)
    assert rows[1:] == ["| **Average** | 0.50 |", "| **No. Token** | 20 |", "| Task 1 | 0.00 |", "| Task 2 | 1.00 |"]
    assert main(["eval-table", str(tmp_path / "run"), "--trials", "3:1"]) == 2
    assert "expected A:B" in capsys.readouterr().err


def test_main_table_puts_our_variants_beside_the_papers_columns_per_suite(tmp_path, capsys):
    from slotvla_eval.paper_table import PAPER_MAIN, main_table_markdown

    from slotvla.cli import main

    tasks = [{"task_num": 1, "task": "a", "instruction": "do a"}, {"task_num": 2, "task": "b", "instruction": "do b"}]
    runs = [{"eval_s": 10.0, "env_steps": 230}]

    def served(suite, variant, successes, gmacs):
        recs = [_record(t, i, ok) | {"suite": suite} for (t, i), ok in zip([("a", 0), ("a", 1), ("b", 0), ("b", 1)],
                                                                              successes, strict=True)]
        policy = {"label": "served", "variant": variant, "gmacs_per_step": gmacs,
                  "checkpoint_digest": f"sha256:{variant}"}
        return build_summary(suite, tasks, recs, runs, policy, planned=4)

    goal = [served("libero_goal", "orc", [1, 1, 0, 1], 0.124), served("libero_goal", "dense", [0, 0, 1, 1], 0.252)]
    obj = [served("libero_object", "oc", [1, 0, 0, 0], 0.089)]
    text = main_table_markdown(goal + obj)
    # the paper's order of suites, and of variants within one (dense, OC, ORC), whatever the order given
    assert text.index("## LIBERO-Goal") < text.index("## LIBERO-Object")
    goal_rows = [x for x in text.split("## LIBERO-Object")[0].splitlines() if x.startswith("| ")]
    assert goal_rows[0] == "|  | Dense (ours) | ORC (ours) | OpenVLA (paper) | OC (paper) | ORC (paper) |"
    assert goal_rows[1] == "| **Average** | 0.50 | 0.75 | 0.77 | 0.77 | 0.86 |"
    assert goal_rows[3] == "| **GMACs / step** | 0.252 | 0.124 | 2,112 | 561 | 697 |"
    paper_task2 = [f"{c.tasks[1]:.2f}" for c in PAPER_MAIN["libero_goal"]]
    assert goal_rows[5] == "| Task 2 | 1.00 | 0.50 | " + " | ".join(paper_task2) + " |"
    assert "checkpoint sha256:dense" in text and "checkpoint sha256:oc" in text
    with pytest.raises(ValueError, match="two runs of libero_goal are variant 'orc'"):
        main_table_markdown([*goal, goal[0]])
    scripted = build_summary("libero_goal", tasks, [_record("a", 0, True)], runs, {"label": "scripted"}, planned=4)
    with pytest.raises(ValueError, match="expected a served checkpoint"):
        main_table_markdown([scripted])
    for name, s in (("g-orc", goal[0]), ("g-dense", goal[1]), ("o-oc", obj[0])):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(s))
    folders = [str(tmp_path / n) for n in ("o-oc", "g-orc", "g-dense")]
    assert main(["eval-table", "--layout", "main", *folders]) == 0
    assert capsys.readouterr().out == text
    assert main(["eval-table", "--layout", "main", "--labels", "x", *folders]) == 2


def test_a_dead_workers_record_keeps_the_steps_it_reported():
    class DiesAfterSteps(_ScriptedWorker):
        def send(self, msg):
            job = msg["job"]
            if job["attempt"] == 0:  # reports 7 policy steps (17 env steps), then the process dies
                self.outbox.append({"type": "progress", "runs": [[job["task"]["name"], job["trial"], 7, 17]]})
                self._dead = "exit code -9"
                return
            super().send(msg)

    seen = []
    jobs = plan_jobs([_task(0, "a")], [1], trials=1, base_seed=0)
    Scheduler(lambda wid: DiesAfterSteps(wid, set(), set(), []), 1, 1, jobs, lambda r, f: seen.append((r, f))).run()
    (crashed, final_flag), (retried, final) = seen
    assert crashed["error"].startswith("worker crashed") and not final_flag
    assert (crashed["steps"], crashed["env_steps"]) == (7, 17)
    assert final and retried["error"] is None and retried["attempt"] == 1


# The L-Goal ablation runs the tables expect, by what each changes in the main run: name -> (variant,
# slots, filter on, kept, carryover on). The folders are named run0..run7 in another order, so a test
# that passes shows the tables read the settings each summary records, never the folder names.
_ABLATED = {
    "oc-main": ("oc", 16, True, 4, True), "orc-main": ("orc", 16, True, 4, True),
    "oc-nofilter": ("oc", 16, False, 4, True), "orc-nofilter": ("orc", 16, False, 4, True),
    "oc-kept8": ("oc", 16, True, 8, True), "orc-kept8": ("orc", 16, True, 8, True),
    "oc-nocarry": ("oc", 16, True, 4, False), "orc-nocarry": ("orc", 16, True, 4, False),
}


def _ablation_run(name, successes: int, gmacs: float, slots=None, kept=None, flt=None, carry=None, facts=True,
                  n_tasks=2, trials=4, eval_s=10.0, cpu_s=None):
    """A served run's summary of `n_tasks` tasks (a, b, ...) x `trials` trials, its first `successes`
    episodes won (task a first), evaluated in `eval_s` seconds (`cpu_s` CPU seconds, if given)."""
    variant, s0, f0, k0, c0 = _ABLATED[name]
    slots, kept = slots or s0, kept or k0
    flt, carry = f0 if flt is None else flt, c0 if carry is None else carry
    objects = kept if flt else slots
    relations = 16 if variant == "orc" else 0
    names = [chr(ord("a") + n) for n in range(n_tasks)]
    keys = [(t, i) for t in names for i in range(trials)]
    recs = [_record(t, i, n < successes) | {"visual_tokens_per_step": float(objects + relations)}
            for n, (t, i) in enumerate(keys)]
    policy = {"label": name, "variant": variant, "preset": "tiny", "gmacs_per_step": gmacs,
              "checkpoint_digest": f"sha256:{name}"}
    if facts:
        policy |= {"slots": slots, "object_tokens": objects, "relation_tokens": relations, "slot_filter": flt,
                   "slot_carryover": carry}
    tasks = [{"task_num": n + 1, "task": t, "instruction": f"do {t}"} for n, t in enumerate(names)]
    return build_summary("libero_goal", tasks, recs, [{"eval_s": eval_s, "env_steps": 230, "cpu_s": cpu_s}], policy,
                         planned=len(keys))


def _write_runs(tmp_path, runs: dict[str, dict]) -> dict[str, str]:
    """Each summary in a folder run0, run1... (in reverse order of the names); {name: folder}."""
    folders = {}
    for i, name in enumerate(reversed(list(runs))):
        folder = tmp_path / f"run{i}"
        folder.mkdir()
        (folder / "summary.json").write_text(json.dumps(runs[name]))
        folders[name] = str(folder)
    return folders


def _tables(text: str) -> dict[str, list[list[str]]]:
    """{section title: rows of cells} of printed Markdown tables."""
    out, title = {}, None
    for line in text.splitlines():
        if line.startswith("## "):
            title = line[3:].rsplit(" (", 1)[0]  # less the suite
            out[title] = []
        elif line.startswith("| ") and not line.startswith("|---"):
            out[title].append([c.strip() for c in line.strip("|").split("|")][1:])
    return out


def test_ablation_tables_place_each_run_by_the_model_settings_its_summary_records(tmp_path, capsys):
    from slotvla_eval.paper_table import ABLATION_TABLES

    from slotvla.cli import main

    runs = {name: _ablation_run(name, successes=i + 1, gmacs=0.1 + i / 100) for i, name in enumerate(_ABLATED)}
    folders = _write_runs(tmp_path, runs)
    assert main(["eval-table", "--layout", "ablations", *folders.values()]) == 0
    tables = _tables(capsys.readouterr().out)
    assert list(tables) == [t.title for t in ABLATION_TABLES.values()]
    # the runs each column must show: "with" and "4 tokens" are the main runs; 16 tokens on 16 slots is
    # the no-filter run (a filter keeping 16 of 16 would pass the same slots)
    columns = {"filter": ["oc-nofilter", "oc-main", "orc-nofilter", "orc-main"],
               "tokens": ["oc-main", "oc-kept8", "oc-nofilter", "orc-main", "orc-kept8", "orc-nofilter"],
               "temporal": ["oc-nocarry", "oc-main", "orc-nocarry", "orc-main"]}
    for table in ABLATION_TABLES.values():
        rows, names = tables[table.title], columns[table.key]
        n = len(names)
        paper = [st.paper[v] for v in ("oc", "orc") for st in table.settings]
        assert rows[0][:n] == [f"{runs[m]['policy']['variant'].upper()} {st.name} (ours)"
                               for m, st in zip(names, list(table.settings) * 2, strict=True)]
        assert rows[0][n:] == [h.replace("(ours)", "(paper)") for h in rows[0][:n]]
        assert rows[1][:n] == [f"{runs[m]['overall']['success_rate']:.2f}" for m in names]
        assert rows[1][n:] == [f"{c.average:.2f}" for c in paper]
        tokens = [runs[m]["policy"]["object_tokens"] + runs[m]["policy"]["relation_tokens"] for m in names]
        assert rows[2][:n] == [str(t) for t in tokens]
        assert rows[3][:n] == [f"{runs[m]['policy']['gmacs_per_step']:.3g}" for m in names]
        assert rows[5][:n] == [f"{runs[m]['per_task']['b']['success_rate']:.2f}" for m in names]
    # task 2 of the paper is printed where the paper gives per-task figures, "-" where it does not
    assert tables["Task-aware slot filtering"][5][4:] == ["1.00", "0.50", "0.40", "0.75"]
    assert tables[ABLATION_TABLES["temporal"].title][5][4:] == ["-", "0.50", "-", "0.75"]
    # one table alone needs only its own runs
    del folders["oc-kept8"], folders["orc-kept8"]
    assert main(["eval-table", "--layout", "temporal", *folders.values()]) == 0
    assert list(_tables(capsys.readouterr().out)) == [ABLATION_TABLES["temporal"].title]
    assert main(["eval-table", "--layout", "ablations", *folders.values()]) == 2
    err = capsys.readouterr().err
    assert "column OC 8 tokens: no OC run passing 8 object tokens" in err


def test_the_papers_ablation_figures_are_those_of_its_tables():
    from slotvla_eval.paper_table import ABLATION_TABLES

    averages = {k: {v: [st.paper[v].average for st in t.settings] for v in ("oc", "orc")}
                for k, t in ABLATION_TABLES.items()}
    assert averages == {"filter": {"oc": [0.77, 0.77], "orc": [0.72, 0.86]},
                        "tokens": {"oc": [0.77, 0.65, 0.77], "orc": [0.86, 0.74, 0.72]},
                        "temporal": {"oc": [0.38, 0.77], "orc": [0.40, 0.86]}}
    for st in ABLATION_TABLES["filter"].settings:  # per-task figures agree with their printed average
        for cell in st.paper.values():
            assert sum(cell.tasks) / len(cell.tasks) == pytest.approx(cell.average, abs=0.02)


@pytest.mark.parametrize(("change", "message"), [
    ({"oc-kept16": ("oc-kept8", {"kept": 16})}, r"column OC 16 tokens: .*run\d and .*run\d both fit"),
    ({"orc-main2": ("orc-main", {})}, r"both the ORC run with the filter on keeping 4"),
    ({"orc-x": ("orc-nocarry", {"flt": False})}, r"run\d: ORC with 16 slots, filter off, carryover off fits no"),
    ({"oc-main": ("oc-main", {"slots": 24})}, r"run\d: slots 16, expected the 24 of the main OC run"),
    ({"oc-nofilter": ("oc-nofilter", {"facts": False})}, r"run\d/summary.json: its policy block records no slots"),
])
def test_ablation_tables_refuse_a_missing_duplicated_or_unplaceable_run(tmp_path, capsys, change, message):
    from slotvla.cli import main

    runs = {name: _ablation_run(name, successes=4, gmacs=0.1) for name in _ABLATED}
    for name, (like, kw) in change.items():
        runs[name] = _ablation_run(like, successes=4, gmacs=0.1, **kw)
    folders = _write_runs(tmp_path, runs)
    assert main(["eval-table", "--layout", "ablations", *folders.values()]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_ablation_tables_refuse_dense_other_suites_and_a_folder_given_twice():
    from slotvla_eval.paper_table import ablation_tables_markdown

    main_oc = _ablation_run("oc-main", 4, 0.1)
    with pytest.raises(ValueError, match="x: policy variant 'dense', expected a served checkpoint of variant oc"):
        ablation_tables_markdown([("x", main_oc | {"policy": main_oc["policy"] | {"variant": "dense"}})])
    with pytest.raises(ValueError, match="x: suite 'libero_object', expected libero_goal"):
        ablation_tables_markdown([("x", main_oc | {"suite": "libero_object"})])
    with pytest.raises(ValueError, match="x given twice"):
        ablation_tables_markdown([("x", main_oc), ("x", main_oc)])
    with pytest.raises(ValueError, match="no ORC run with the filter on"):
        ablation_tables_markdown([("x", main_oc)])
