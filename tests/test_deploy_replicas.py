"""Two `slotvla serve` replicas behind Debian's nginx with deploy/balancer/nginx.conf, on loopback.

32 LIBERO episodes of the evaluator go through the balancer. Affinity: every call of an episode that
got an answer was answered by one replica (nginx's access log names the upstream of each call, by the
`slotvla-episode` key), and no replica was ever asked about an episode it did not hold (each replica's
own Prometheus NOT_FOUND counter is 0 until a replica is killed). Failover: one replica is killed
mid-run; its episodes hear NOT_FOUND from the other and restart there through the evaluator's restart
path; every episode is recorded once, none lost, none with an error.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import _debian
import pytest
from prometheus_client.parser import text_string_to_metric_families
from slotvla_eval.config import EvalConfig, PolicyConfig, WorkerConfig
from slotvla_eval.results import read_jsonl
from slotvla_eval.runner import run_eval

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "slotvla-orc-tiny"
EPISODES = 32
STEPS = 4  # policy steps per episode, after LIBERO's 10 settle steps


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Replica:
    """One `slotvla serve` process on loopback, with its own metrics port."""

    def __init__(self, name: str, folder: Path):
        ready = folder / f"{name}.ready.json"
        self.log = folder / f"{name}.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "slotvla.cli", "serve", "--checkpoint", str(CHECKPOINT), "--host", "127.0.0.1",
             "--port", "0", "--metrics-port", "0", "--ready-file", str(ready), "--no-warmup"],
            stdout=self.log.open("w"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + 240
        while not ready.exists():
            assert self.proc.poll() is None, self.log.read_text()
            assert time.monotonic() < deadline, f"{name} did not become ready"
            time.sleep(0.2)
        info = json.loads(ready.read_text())
        self.address = f"127.0.0.1:{info['port']}"
        self.metrics_url = f"http://127.0.0.1:{info['metrics_port']}/metrics"

    def scrape(self) -> dict[tuple[str, tuple], float]:
        """{(sample name, sorted labels): value} from the replica's /metrics."""
        text = urllib.request.urlopen(self.metrics_url, timeout=10).read().decode()
        return {
            (s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(text)
            for s in family.samples
        }

    def count(self, name: str, **labels) -> float:
        want = tuple(sorted(labels.items()))
        return sum(v for (n, ls), v in self.scrape().items() if n == name and all(item in ls for item in want))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(30)


def balancer_config(replicas: list[Replica], listen: str, access_log: Path) -> str:
    """deploy/balancer/nginx.conf with loopback replicas, listen address and log file."""
    text = (ROOT / "deploy" / "balancer" / "nginx.conf").read_text()
    servers = re.findall(r"^\s*server slotvla-\d+:50051 .*;$", text, flags=re.M)
    assert len(servers) == len(replicas), servers
    for line, replica in zip(servers, replicas, strict=True):
        text = text.replace(line, re.sub(r"slotvla-\d+:50051", replica.address, line))
    assert "listen 50051 http2;" in text and "access_log /dev/stdout slotvla;" in text
    text = text.replace("listen 50051 http2;", f"listen {listen} http2;")
    return text.replace("access_log /dev/stdout slotvla;", f"access_log {access_log} slotvla;")


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    _debian.ensure({"nginx": "nginx-light"})
    tmp_path = tmp_path_factory.mktemp("replicas")
    replicas = [Replica(f"replica-{i}", tmp_path) for i in range(2)]
    port = _free_port()
    access_log = tmp_path / "access.log"
    conf = tmp_path / "nginx.conf"
    conf.write_text(balancer_config(replicas, f"127.0.0.1:{port}", access_log))
    globals_ = f"daemon off; pid {tmp_path}/nginx.pid; error_log {tmp_path}/error.log info;"
    subprocess.run(["nginx", "-t", "-p", str(tmp_path), "-c", str(conf), "-g", globals_], check=True,
                   capture_output=True)  # fmt: skip
    nginx = subprocess.Popen(["nginx", "-p", str(tmp_path), "-c", str(conf), "-g", globals_])
    try:
        deadline = time.monotonic() + 30
        while True:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert nginx.poll() is None and time.monotonic() < deadline, (tmp_path / "error.log").read_text()
            time.sleep(0.1)
        yield f"127.0.0.1:{port}", replicas, access_log
    finally:
        nginx.send_signal(signal.SIGQUIT)  # graceful: finish the calls in flight, then exit
        nginx.wait(30)
        for r in replicas:
            r.stop()


def _calls(access_log: Path) -> list[tuple[float, str, str, str, str]]:
    """(time, method, episode id, upstream that answered, grpc status or "-") of every logged call."""
    out = []
    for line in access_log.read_text().splitlines():
        t, uri, episode, upstreams, trailer, header = line.split("|")
        # "A, B" when nginx could not connect to A and went on to B; B answered
        status = trailer.split(", ")[-1] if trailer.split(", ")[-1] != "-" else header.split(", ")[-1]
        out.append((float(t), uri.rsplit("/", 1)[-1], episode, upstreams.split(", ")[-1], status))
    return out


def test_a_streamed_episode_stays_with_the_replica_its_start_went_to(deployment):
    import numpy as np
    from slotvla_client import PolicyClient

    target, replicas, access_log = deployment
    ids = []
    with PolicyClient(target, timeout_s=30) as client:
        info = client.model_info()
        s = info.image_size
        obs = ({c: np.zeros((s, s, 3), np.uint8) for c in info.cameras}, np.zeros(info.proprio_dim, np.float32))
        for i in range(16):  # random ids: all on one replica has odds 2 * 2**-16
            with client.stream_episode("open the drawer", seed=i) as episode:
                for _ in range(2):
                    episode.act(*obs)
            ids.append(episode.episode_id)
    time.sleep(0.5)  # nginx logs a call when it ends
    seen: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for _t, method, episode, upstream, status in _calls(access_log):
        if episode in ids:
            assert status == "0", (method, episode, status)
            seen[episode][method].add(upstream)
    for episode in ids:
        assert set(seen[episode]) == {"StartEpisode", "StreamEpisode"}
        (start,) = seen[episode]["StartEpisode"]
        assert seen[episode]["StreamEpisode"] == {start}
    assert {up for e in ids for up in seen[e]["StartEpisode"]} == {r.address for r in replicas}


@pytest.mark.timeout(3600)  # 32 rendered episodes: 20 min on a 2-core machine at load 14, past the suite-wide 900 s
def test_episodes_stay_on_one_replica_and_a_killed_replicas_episodes_restart_on_the_other(deployment, tmp_path):
    target, replicas, access_log = deployment
    t_start = time.time()
    victim, survivor = replicas
    out = tmp_path / "eval"
    policy = PolicyConfig(kind="served", target=target, deadline_s=30.0, server_wait_s=60.0)
    worker = WorkerConfig(policy=policy, inflight=2, max_policy_steps=STEPS)
    cfg = EvalConfig(suite="libero_goal", tasks="1", trials=EPISODES, workers=2, out=str(out), worker=worker,
                     progress=False)  # fmt: skip

    # Kill the victim mid-run, at a moment when it holds live episodes (so that some must restart).
    killed: dict[str, object] = {}

    def kill_mid_run() -> None:
        deadline = time.monotonic() + 900
        while time.monotonic() < deadline:
            records = len(read_jsonl(out / "episodes.jsonl")) if (out / "episodes.jsonl").exists() else 0
            if records >= EPISODES // 4 and victim.count("slotvla_live_episodes") >= 1:
                killed["not_found_before"] = [r.count("slotvla_errors_total", method="Act", code="NOT_FOUND")
                                              for r in replicas]
                killed["starts_before"] = [r.count("slotvla_requests_total", method="StartEpisode") for r in replicas]
                killed["records_before"] = records
                killed["at"] = time.time()
                victim.stop()
                return
            time.sleep(0.2)

    killer = threading.Thread(target=kill_mid_run, daemon=True)
    killer.start()
    summary = run_eval(cfg, write_plots_files=False)
    killer.join(60)
    assert "at" in killed, "the run ended before the victim was killed"

    # Nothing lost, nothing counted twice, nothing failed.
    records = read_jsonl(out / "episodes.jsonl")
    trials = sorted(r["trial"] for r in records)
    assert trials == list(range(EPISODES)), trials
    assert [r["error"] for r in records if r["error"]] == []
    assert all(r["steps"] == STEPS or r["success"] for r in records)
    restarted = sum(r["restarted"] for r in records)
    assert restarted >= 1 and summary["overall"]["restarted"] == restarted
    assert summary["overall"]["episodes"] == EPISODES and summary["overall"]["errors"] == 0
    assert killed["records_before"] < EPISODES  # it was mid-run

    # Affinity, by each replica's own metrics: both served episodes, and until the kill no Act ever
    # reached a replica that did not hold its episode (that Act would have been NOT_FOUND; the module's
    # streamed episodes did not make any either). EndEpisode may be NOT_FOUND: before each episode the
    # evaluator ends the id an earlier attempt of its job might have left open, which is usually none.
    assert killed["not_found_before"] == [0, 0]
    assert all(n > 0 for n in killed["starts_before"]), killed["starts_before"]
    # After it, each lost episode was found missing once, by the survivor, and restarted.
    assert survivor.count("slotvla_errors_total", method="Act", code="NOT_FOUND") == restarted

    # Affinity, by the balancer's log: every answered call of an episode came from one replica, and
    # that replica is the one its StartEpisode went to.
    # A restarted episode keeps its job-named id, so each life of an id (from one StartEpisode to the
    # next) is an episode of its own here.
    answered: dict[tuple[str, int], set[str]] = defaultdict(set)
    started: dict[tuple[str, int], str] = {}
    lives: dict[str, int] = defaultdict(int)
    for t, method, episode, upstream, status in _calls(access_log):
        if t < t_start:
            continue  # an earlier test's
        if method == "StartEpisode" and status == "0":
            lives[episode] += 1
            started[(episode, lives[episode])] = upstream
        if episode != "-" and status == "0":
            answered[(episode, lives[episode])].add(upstream)
    assert len(started) == EPISODES + restarted
    split = {e: ups for e, ups in answered.items() if len(ups) != 1}
    assert split == {}
    assert all(answered[e] == {up} for e, up in started.items())
    assert {up for up in started.values()} == {victim.address, survivor.address}
