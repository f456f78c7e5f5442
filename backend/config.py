"""The server's one Settings object (pydantic-settings): environment variables ``WINGBEAT_*``.

    WINGBEAT_LINK=udpin:0.0.0.0:14550 WINGBEAT_PORT=8080 wingbeat serve

Times in s, rates in Hz. The server binds 127.0.0.1 unless told otherwise; bound anywhere else it needs
``WINGBEAT_TOKEN`` (changes, replay control and commands then ask for ``Authorization: Bearer <token>``).
"""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Server configuration; every field can be set as ``WINGBEAT_<NAME>`` (e.g. ``WINGBEAT_WS_RATE_HZ``)."""

    model_config = SettingsConfigDict(env_prefix="WINGBEAT_", frozen=True, extra="forbid")

    host: str = "127.0.0.1"  # interface the HTTP server binds
    port: int = Field(8000, ge=0, le=65535)  # HTTP port
    link: str | None = None  # MAVLink URL of the live source (udpin:0.0.0.0:14550, tcp:HOST:PORT, /dev/..:BAUD)
    log: Path | None = None  # a .tlog/.bin/.ulg replayed as the source when no link is given
    ws_rate_hz: float = Field(25.0, gt=0.0, le=200.0)  # WebSocket frames per second per client
    history_s: float = Field(600.0, gt=0.0, le=86_400.0)  # span of the decimated history ring buffers
    history_rate_hz: float = Field(50.0, gt=0.0, le=1000.0)  # decimated history rate (vehicle time)
    trajectory_rate_hz: float = Field(10.0, gt=0.0, le=1000.0)  # rate of our and onboard trajectory points
    health_interval_s: float = Field(0.5, gt=0.0, le=60.0)  # link health is copied into the store this often
    data_dir: Path = Path("data")  # recordings and flight library
    # replayable logs (GET /api/logs, POST /api/replay, uploads); created on the first upload
    log_dir: Path = Field(default_factory=lambda values: values["data_dir"] / "logs")
    max_upload_mb: float = Field(1024.0, gt=0.0)  # largest log upload, MiB (2**20 bytes)
    token: str | None = Field(None, min_length=8)  # API token for changes and commands (None: none, loopback only)

    @model_validator(mode="after")
    def _token_beyond_loopback(self) -> Settings:
        """Commands reach a real vehicle: a server others can reach must ask them for the token."""
        if self.token is None and not _is_loopback(self.host):
            raise ValueError(f"serving on {self.host} (beyond this machine) needs an API token: set WINGBEAT_TOKEN "
                             "(at least 8 characters), or bind 127.0.0.1")
        return self


def _is_loopback(host: str) -> bool:
    """``host`` names this machine only ("localhost", 127.x.x.x, ::1)."""
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
