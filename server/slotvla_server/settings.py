"""Server settings: `slotvla serve` flags over `SLOTVLA_*` environment variables over defaults.

Parsed once at the entry point (pydantic-settings); everything below takes the frozen object.
Example: `SLOTVLA_MAX_BATCH=32 SLOTVLA_TOKEN=secret slotvla serve --checkpoint ckpt/`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class ServerSettings(BaseSettings):
    """Everything `slotvla serve` can be told; each field is also `SLOTVLA_<NAME>` in the environment."""

    model_config = SettingsConfigDict(env_prefix="SLOTVLA_", frozen=True, extra="forbid")

    checkpoint: Path | None = Field(None, description="checkpoint directory (config.json + model.safetensors)")
    device: str = Field("cpu", description="torch device: cpu, cuda or cuda:N")
    host: str = Field("0.0.0.0", description="address to bind the gRPC port on")
    port: int = Field(50051, ge=0, le=65535, description="gRPC port (0: any free port)")
    metrics_port: int = Field(9090, ge=-1, le=65535, description="Prometheus port (0: any free port, -1: off)")
    metrics_host: str | None = Field(
        None, description="address to bind the metrics port on (default: host; the port has no auth or TLS)"
    )
    max_batch: int = Field(16, ge=1, le=1024, description="episodes per model step, at most")
    max_delay_ms: float = Field(5.0, ge=0.0, le=10_000.0, description="a batch closes after this long with no new Act")
    max_episodes: int = Field(4096, ge=1, description="live episodes, at most (then RESOURCE_EXHAUSTED)")
    idle_ttl_s: float = Field(300.0, gt=0.0, description="an episode without calls for this long is ended")
    sweep_interval_s: float = Field(5.0, gt=0.0, description="how often idle episodes are looked for")
    max_message_bytes: int = Field(4 * 1024 * 1024, ge=1024, description="largest request accepted")
    token: SecretStr | None = Field(None, description="bearer token every call must carry (none: no auth)")
    tokens_file: Path | None = Field(
        None, description='JSON {"client name": "token", ...}: named clients, each seeing only its own episodes'
    )
    tls_cert: Path | None = Field(None, description="PEM certificate chain; with tls_key, serve TLS")
    tls_key: Path | None = Field(None, description="PEM private key for tls_cert")
    grace_s: float = Field(30.0, ge=0.0, description="on SIGTERM, how long in-flight calls may still take")
    torch_threads: int | None = Field(None, ge=1, description="torch intra-op threads (default: usable cores)")
    malloc_arenas: int = Field(
        2, ge=0, description="glibc malloc arenas, 0: glibc's default (8 per core); see commands/serve.py"
    )
    inline_lone_steps: bool = Field(
        True, description="step a lone episode on the event loop thread (saves two thread hand-offs)"
    )
    warmup: bool = Field(True, description="run model steps before reporting SERVING")
    log_level: str = Field("INFO", description="server log level")

    @field_validator("device")
    @classmethod
    def _device(cls, value: str) -> str:
        if value != "cpu" and not value.startswith("cuda"):
            raise ValueError(f"device is {value!r}, expected 'cpu', 'cuda' or 'cuda:N'")
        return value

    @model_validator(mode="after")
    def _tls_pair(self) -> ServerSettings:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together: give both (TLS) or neither (plaintext)")
        return self

    @model_validator(mode="after")
    def _tokens(self) -> ServerSettings:
        if self.tokens_file is not None:
            clients = load_tokens_file(self.tokens_file)
            if self.token is not None and self.token.get_secret_value() in clients:
                raise ValueError(
                    f"token is also a token of client {clients[self.token.get_secret_value()]!r} "
                    f"in {self.tokens_file}: give each client its own token"
                )
        return self

    @property
    def metrics_address(self) -> str:
        """Where the metrics port binds: metrics_host, else the gRPC host."""
        return self.metrics_host if self.metrics_host is not None else self.host

    @property
    def max_delay_s(self) -> float:
        """max_delay_ms in seconds."""
        return self.max_delay_ms / 1000.0

    def token_value(self) -> str | None:
        """The bearer token in clear, for the interceptor only."""
        return self.token.get_secret_value() if self.token else None

    def client_tokens(self) -> dict[str, str]:
        """{token: client name} for the interceptor: `token` is the anonymous client "", `tokens_file`
        names the others. Empty: no authentication."""
        out = load_tokens_file(self.tokens_file) if self.tokens_file is not None else {}
        if self.token is not None:
            out[self.token.get_secret_value()] = ""
        return out


_CLIENT_NAME = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def load_tokens_file(path: Path) -> dict[str, str]:
    """{token: client name} from a JSON object {"client name": "token", ...}, every name and token checked."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(
            f'tokens_file {path} is not readable JSON ({type(exc).__name__}): expected {{"client name": "token", ...}}'
        ) from None
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f'tokens_file {path} holds no clients: expected {{"client name": "token", ...}}')
    out: dict[str, str] = {}
    for name, token in raw.items():
        if not _CLIENT_NAME.match(name):
            raise ValueError(f"tokens_file {path}: client name {name[:64]!r} is not 1 to 64 of [A-Za-z0-9._-]")
        if not isinstance(token, str) or len(token) < 16 or not token.isprintable() or " " in token:
            raise ValueError(
                f"tokens_file {path}: the token of {name!r} is not a string of at least 16 "
                "printable characters without spaces"
            )
        if token in out:
            raise ValueError(
                f"tokens_file {path}: {name!r} and {out[token]!r} have the same token, expected one token per client"
            )
        out[token] = name
    return out
