"""The API's one settings object, read from the environment (``SWARMTRACK_API_*``).

``SWARMTRACK_API_TOKEN`` is the bearer token every ``/api/v1`` route and ``/metrics`` need; when
it is unset, :func:`resolve_token` generates one into the mission directory (``api_token``,
mode 0600) at first start and reuses it afterwards. The token is never logged.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

TOKEN_FILE = "api_token"


class Settings(BaseSettings):
    """Where the API listens and how it streams; ``token`` None until :func:`resolve_token`."""

    model_config = SettingsConfigDict(env_prefix="SWARMTRACK_API_", extra="ignore")

    token: SecretStr | None = None
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    stream_rate_hz: float = Field(default=10.0, ge=0.1, le=50.0)
    max_missions: int = Field(default=200, ge=1)
    # a request body (the largest inline scenario is a few kB) and live streams at once (the
    # dashboard opens one; each costs a snapshot per event on the station's loop)
    max_body_bytes: int = Field(default=1 << 20, ge=1024, le=64 << 20)
    max_streams: int = Field(default=8, ge=1, le=256)
    # the API process's scheduling priority once the missions' fork server runs
    # (swarmtrack.priority): "idle" runs it on the CPU time the control loop leaves
    priority: Literal["idle", "nice", "normal"] = "idle"
    # CPUs of this machine the missions' stations fly on, alone: the API's process then runs
    # on the others ("0" or "0,2-3", as taskset takes them; unset: every CPU, shared)
    station_cpus: str = ""

    @field_validator("station_cpus")
    @classmethod
    def _cpus_here(cls, value: str) -> str:
        cpus = parse_cpu_list(value)
        if cpus is None:
            return value
        here = os.sched_getaffinity(0)
        if not cpus <= here:
            raise ValueError(f"station CPUs {sorted(cpus)} are not all among this "
                             f"process's CPUs {sorted(here)}")
        if cpus == here:
            raise ValueError("station CPUs must leave at least one CPU to the API")
        return value

    @property
    def station_cpu_set(self) -> frozenset[int] | None:
        return parse_cpu_list(self.station_cpus)


def parse_cpu_list(text: str) -> frozenset[int] | None:
    """``"0,2-3"`` → ``{0, 2, 3}``; ``""`` or ``"none"`` → None."""
    text = text.strip()
    if text.lower() in ("", "none"):
        return None
    cpus: set[int] = set()
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        if not first.isdigit() or (dash and not last.isdigit()):
            raise ValueError(f"not a CPU list (e.g. 0 or 0,2-3): {text!r}")
        lo, hi = int(first), int(last if dash else first)
        if hi < lo or hi > 4095:
            raise ValueError(f"not a CPU range: {part.strip()!r}")
        cpus.update(range(lo, hi + 1))
    return frozenset(cpus)


def resolve_token(settings: Settings, mission_dir: Path | None) -> tuple[str, bool]:
    """``(token, generated)``: the environment's token, else the mission directory's saved one,
    else a new one (saved there when a directory is given; ``generated`` is then True)."""
    if settings.token is not None and settings.token.get_secret_value():
        return settings.token.get_secret_value(), False
    path = None if mission_dir is None else mission_dir / TOKEN_FILE
    if path is not None and path.is_file():
        saved = path.read_text(encoding="utf-8").strip()
        if saved:
            return saved, False
    token = secrets.token_urlsafe(32)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(token + "\n")
    return token, True
