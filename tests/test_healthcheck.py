"""`python -m slotvla_server.healthcheck` follows the server it checks: with the image's
`SLOTVLA_READY_FILE` set, a `slotvla serve` given `--port` and `--tls-cert` as flags (as after the image
name) is found on that port and checked over TLS; before the ready file exists it is unhealthy."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from slotvla_server.healthcheck import main

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "checkpoints" / "slotvla-orc-tiny"


@pytest.fixture()
def certificate(tmp_path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_health_follows_port_and_tls_given_as_flags(certificate, tmp_path, monkeypatch):
    cert, key = certificate
    ready = tmp_path / "ready.json"
    port = _free_port()
    env = {**os.environ, "SLOTVLA_READY_FILE": str(ready), "SLOTVLA_PORT": "1"}  # the flag must win over this
    log = open(tmp_path / "server.log", "w")  # noqa: SIM115  (the process outlives this line)
    proc = subprocess.Popen(
        [sys.executable, "-m", "slotvla.cli", "serve", "--checkpoint", str(CHECKPOINT), "--port", str(port),
         "--tls-cert", str(cert), "--tls-key", str(key), "--metrics-port", "-1", "--no-warmup"],
        stdout=log, stderr=subprocess.STDOUT, env=env,
    )  # fmt: skip
    monkeypatch.setenv("SLOTVLA_READY_FILE", str(ready))
    monkeypatch.setenv("SLOTVLA_PORT", "1")
    try:
        assert main([]) == 1  # not SERVING yet: no ready file
        deadline = time.monotonic() + 180
        while not ready.exists():
            assert proc.poll() is None, (tmp_path / "server.log").read_text()
            assert time.monotonic() < deadline, "server did not become ready"
            time.sleep(0.1)
        assert main([]) == 0  # found on --port, over TLS with the server's certificate
        assert main(["--target", f"localhost:{port}"]) == 1  # plaintext to a TLS port: no answer
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
        assert main(["--timeout-s", "1"]) == 1  # stopped: the stale ready file leads nowhere
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


def test_a_stale_ready_file_is_removed_when_the_server_starts(tmp_path):
    ready = tmp_path / "ready.json"
    ready.write_text('{"port": 1, "host": "0.0.0.0", "tls_cert": null}')
    proc = subprocess.Popen(
        [sys.executable, "-m", "slotvla.cli", "serve", "--checkpoint", str(tmp_path / "missing"), "--port", "0",
         "--metrics-port", "-1", "--ready-file", str(ready)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.wait(120) != 0  # the checkpoint does not exist, so it never gets to SERVING
    assert not ready.exists()
