"""`run_eval`: plan the episodes, skip those already in the log, run the rest, write every result file."""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from slotvla.cpu_time import process_cpu_s
from slotvla.libero.env import parse_task_list, suite_tasks, table_order
from slotvla.libero.protocol import check_suite
from slotvla_eval.config import EvalConfig, WorkerConfig
from slotvla_eval.jobs import plan_jobs
from slotvla_eval.progress import Progress
from slotvla_eval.results import EpisodeLog
from slotvla_eval.scheduler import Scheduler
from slotvla_eval.summary import build_summary, write_summary


def _served_model(policy) -> str:
    """The served checkpoint's digest (ModelInfo), waiting up to `server_wait_s` for the server."""
    from slotvla_client import PolicyClient

    client = PolicyClient(policy.target, token=policy.token, timeout_s=10.0)
    try:
        client.wait_until_ready(policy.server_wait_s)
        return client.model_info().checkpoint_digest
    finally:
        client.close()


def _identity(cfg: EvalConfig) -> dict:
    """What must match for a folder to be resumed: the episodes' meaning, not how they are spread.

    A served policy is the checkpoint it serves, not its address: a server restarted on another port
    (the main job picks free ports) resumes the folder, another checkpoint on the same port does not.
    """
    p = cfg.worker.policy
    return {"suite": cfg.suite, "seed": cfg.seed, "policy": p.kind,
            "model": _served_model(p) if p.kind == "served" else "",
            "max_policy_steps": cfg.worker.max_policy_steps}


def run_eval(cfg: EvalConfig, make_worker: Callable[[int], object] | None = None,
             write_plots_files: bool = True) -> dict:
    """Run (or resume) the evaluation `cfg` describes; returns the summary written to `cfg.out`.

    `make_worker(worker_id)` overrides where workers run (tests hand in thread workers); by default
    they are spawned processes, or Ray actors when `cfg.ray_address` is set.
    """
    check_suite(cfg.suite)
    tasks = parse_task_list(cfg.suite, cfg.tasks)
    numbers = {t.name: i + 1 for i, t in enumerate(table_order(suite_tasks(cfg.suite)))}
    task_nums = [numbers[t.name] for t in tasks]
    log = EpisodeLog(cfg.out)
    log.check_run(_identity(cfg))
    out = Path(cfg.out)
    worker_cfg = cfg.worker
    if worker_cfg.video_dir is not None and not os.path.isabs(worker_cfg.video_dir):
        worker_cfg = replace(worker_cfg, video_dir=str(out / worker_cfg.video_dir))

    # Server episode ids name the output folder, so a resumed run (or a worker that inherits a
    # crashed one's job) can end what an earlier attempt left open on the server.
    run = hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:12]
    jobs = [replace(j, run=run) for j in plan_jobs(tasks, task_nums, cfg.trials, cfg.seed)]
    planned_keys = {j.key for j in jobs}
    done, attempts = log.state()
    todo = [replace(j, attempt=attempts.get(j.key, 0)) for j in jobs if j.key not in done]

    if make_worker is None:
        make_worker = _default_workers(cfg, worker_cfg)
    progress = Progress(len(jobs), len(jobs) - len(todo), enabled=cfg.progress, desc=cfg.suite)

    def on_record(record: dict, final: bool) -> None:
        log.append(record)
        progress.update(record, final)

    t0, cpu0 = time.perf_counter(), process_cpu_s()
    scheduler = Scheduler(make_worker, min(cfg.workers, max(1, len(todo))), worker_cfg.inflight, todo,
                          on_record)
    try:
        if todo:
            scheduler.run()
    finally:
        progress.close()
        eval_s = time.perf_counter() - t0
        # this process and the local workers it joined; Ray actors run elsewhere, so a Ray run has none
        cpu_s = None if cfg.ray_address else round(process_cpu_s() - cpu0, 1)
        if todo:
            log.add_run({"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() - eval_s)),
                         "eval_s": round(eval_s, 3), "cpu_s": cpu_s, "env_steps": progress.env_steps,
                         "episodes": progress.finished, "workers": cfg.workers,
                         "backend": "ray" if cfg.ray_address else "local"})

    policy = scheduler.policy or _served_policy_now(cfg) or _previous_policy(out) or {"label": cfg.worker.policy.kind}
    finals = [r for k, r in log.finals().items() if k in planned_keys]
    task_rows = [{"task_num": n, "task": t.name, "instruction": t.instruction}
                 for t, n in zip(tasks, task_nums, strict=True)]
    summary = build_summary(cfg.suite, task_rows, finals, log.runs(), policy, len(jobs))
    write_summary(out, summary)
    if write_plots_files:
        from slotvla_eval.plots import write_plots

        write_plots(out, summary, finals)
    return summary


def _served_policy_now(cfg: EvalConfig) -> dict | None:
    """A served policy's summary block from its ModelInfo now (None for other kinds): a resumed folder
    with no episode left to run still records what this version reads from the server, e.g. the
    ablation settings; `_identity` has checked that the server serves the folder's checkpoint."""
    if cfg.worker.policy.kind != "served":
        return None
    from slotvla_eval.policies import ServedDriver
    from slotvla_eval.worker import policy_summary

    driver = ServedDriver(cfg.worker.policy)
    try:
        return policy_summary(driver)
    finally:
        driver.close()


def _previous_policy(out: Path) -> dict | None:
    import json

    path = out / "summary.json"
    if path.exists():
        return json.loads(path.read_text()).get("policy")
    return None


def _default_workers(cfg: EvalConfig, worker_cfg: WorkerConfig) -> Callable[[int], object]:
    if cfg.ray_address:
        from slotvla_eval.backends import RayWorker, connect_ray

        connect_ray(cfg.ray_address, num_cpus=cfg.workers)
        return lambda wid: RayWorker(worker_cfg, wid)
    from slotvla_eval.backends import ProcessWorker

    return lambda wid: ProcessWorker(worker_cfg, wid)
