"""ServerSettings: SLOTVLA_* environment variables, flags over them, and errors that name the field."""

from __future__ import annotations

import argparse

import pytest
from pydantic import ValidationError
from slotvla_server.commands import serve
from slotvla_server.settings import ServerSettings


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    serve.add_arguments(parser)
    return parser.parse_args(argv)


def test_defaults():
    s = ServerSettings()
    assert (s.port, s.metrics_port, s.max_batch, s.idle_ttl_s, s.device) == (50051, 9090, 16, 300.0, "cpu")
    assert s.token is None and s.tls_cert is None


def test_environment_then_flags(monkeypatch):
    monkeypatch.setenv("SLOTVLA_MAX_BATCH", "32")
    monkeypatch.setenv("SLOTVLA_PORT", "6000")
    monkeypatch.setenv("SLOTVLA_TOKEN", "from-env")
    s = serve.settings_from(parse(["--port", "7000", "--checkpoint", "ckpt"]))
    assert s.max_batch == 32 and s.port == 7000 and str(s.checkpoint) == "ckpt"
    assert s.token_value() == "from-env" and "from-env" not in repr(s)  # the secret stays out of logs


def test_no_warmup_flag():
    assert serve.settings_from(parse(["--no-warmup"])).warmup is False
    assert serve.settings_from(parse([])).warmup is True


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_batch": 0}, "max_batch"),
        ({"port": 70000}, "port"),
        ({"device": "tpu"}, "device is 'tpu'"),
        ({"tls_cert": "a.crt"}, "tls_cert and tls_key go together"),
        ({"idle_ttl_s": 0}, "idle_ttl_s"),
    ],
)
def test_bad_values_name_the_field(kwargs, field):
    with pytest.raises(ValidationError, match=field):
        ServerSettings(**kwargs)


def test_serve_reports_bad_settings_without_a_traceback(capsys):
    assert serve.run(parse(["--max-batch", "0"])) == 2
    assert "max_batch" in capsys.readouterr().err
    assert serve.run(parse([])) == 2  # no checkpoint
    assert "--checkpoint" in capsys.readouterr().err


def test_metrics_port_binds_where_the_grpc_port_does_unless_told(monkeypatch):
    monkeypatch.delenv("SLOTVLA_METRICS_HOST", raising=False)
    assert serve.settings_from(parse(["--host", "127.0.0.1"])).metrics_address == "127.0.0.1"
    s = serve.settings_from(parse(["--host", "127.0.0.1", "--metrics-host", "0.0.0.0"]))
    assert s.metrics_address == "0.0.0.0"


def test_tokens_file_names_clients_and_bad_files_say_why(tmp_path):
    good = tmp_path / "tokens.json"
    good.write_text('{"alice": "alice-token-0123456789", "bob": "bob-token-0123456789ab"}')
    s = serve.settings_from(parse(["--tokens", str(good), "--token", "shared-token"]))
    assert s.client_tokens() == {"alice-token-0123456789": "alice", "bob-token-0123456789ab": "bob", "shared-token": ""}
    assert "alice-token" not in repr(s)
    for text, why in [
        ("not json", "not readable JSON"),
        ("{}", "holds no clients"),
        ('{"a b": "token-0123456789abcdef"}', "client name"),
        ('{"alice": "short"}', "at least 16"),
        ('{"a": "same-token-0123456789", "b": "same-token-0123456789"}', "same token"),
    ]:
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(ValidationError, match=why):
            ServerSettings(tokens_file=bad)
