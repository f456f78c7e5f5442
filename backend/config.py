"""The server's one Settings object (pydantic-settings): environment variables ``WINGBEAT_*``.

    WINGBEAT_LINK=udpin:0.0.0.0:14550 WINGBEAT_PORT=8080 wingbeat serve

Times in s, rates in Hz. The server binds 127.0.0.1 unless told otherwise. Changes (links, replay,
commands) always need ``Authorization: Bearer <token>``: ``WINGBEAT_TOKEN``, else a token generated when
the settings are made (the server prints the dashboard URL carrying it). Viewing (reads, telemetry, the 3D
scene) needs the token too when ``WINGBEAT_PRIVATE_VIEW`` says so; by default only beyond loopback.
Requests must name the server by a host it answers to (``host_names``: DNS rebinding is refused).
Live sessions are recorded into ``data_dir/recordings`` unless ``record`` is off. Logs are read under
bounds (``max_unpacked_mb``, ``log_memory_mb``: :mod:`backend.link.log_process`), their temporary files
kept in ``temp_dir``.
"""

from __future__ import annotations

import ipaddress
import secrets
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from backend.link.scratch import default_temp_dir

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")  # names every server answers to
WILDCARD_HOSTS = ("0.0.0.0", "::", "")  # binds that name no host
MIB = 2**20  # bytes


def new_token() -> str:
    """A fresh API token: 32 random bytes, URL-safe (43 characters)."""
    return secrets.token_urlsafe(32)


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
    record: bool = True  # every live link session is recorded into data_dir/recordings (a .tlog each)
    record_min_free_mb: float = Field(512.0, ge=0.0)  # recording stops before the disk has less free, MiB
    # replayable logs (GET /api/logs, POST /api/replay, uploads); created on the first upload
    log_dir: Path = Field(default_factory=lambda values: values["data_dir"] / "logs")
    max_upload_mb: float = Field(1024.0, gt=0.0)  # largest log upload, MiB (2**20 bytes)
    max_unpacked_mb: float = Field(4096.0, gt=0.0)  # most a .gz log may decompress to, MiB (also <= 100x its size)
    log_memory_mb: float | None = Field(None, gt=0.0)  # address space of a log reader, MiB (None: half the RAM)
    temp_dir: Path = Field(default_factory=default_temp_dir)  # the station's temporary files (stale ones removed)
    token: str = Field(default_factory=new_token, min_length=8)  # API token of changes (default: generated)
    # names the server answers to besides the bound host and loopback: WINGBEAT_ALLOWED_HOSTS=gcs.local,10.0.0.5
    allowed_hosts: Annotated[tuple[str, ...], NoDecode] = ()
    private_view: bool | None = None  # viewing needs the token too (None: only when bound beyond loopback)
    # the live link hears only these vehicles: WINGBEAT_SYSIDS=1,2 (empty: any; on UDP the first one's address)
    sysids: Annotated[tuple[Annotated[int, Field(ge=1, le=255)], ...], NoDecode] = ()
    # MAVLink 2 signing of the live link: a passphrase (its SHA-256 is the key, as MAVProxy's) or 64 hex digits
    signing_key: SecretStr | None = Field(None, min_length=8)
    # the review map's tiles ({z}/{x}/{y} as Leaflet fills them in; "" for none: the track on a plain background)
    map_tiles_url: str = Field("https://tile.openstreetmap.org/{z}/{x}/{y}.png", max_length=2000)
    map_tiles_attribution: str = Field("&copy; OpenStreetMap contributors", max_length=500)  # shown on the map

    @field_validator("allowed_hosts", "sysids", mode="before")
    @classmethod
    def _comma_separated(cls, value: Any) -> Any:
        """``WINGBEAT_ALLOWED_HOSTS`` and ``WINGBEAT_SYSIDS`` are comma-separated lists."""
        if isinstance(value, str):
            return tuple(name.strip() for name in value.split(",") if name.strip())
        return value

    @property
    def host_names(self) -> frozenset[str]:
        """The names (lower case) a request's Host may carry: the bound host, loopback, ``allowed_hosts``."""
        bound = () if self.host in WILDCARD_HOSTS else (self.host,)
        return frozenset(name.lower() for name in (*LOOPBACK_NAMES, *bound, *self.allowed_hosts))

    @property
    def recordings_dir(self) -> Path:
        """Where live sessions are recorded: ``data_dir/recordings``."""
        return self.data_dir / "recordings"

    @property
    def log_memory_bytes(self) -> int | None:
        """``log_memory_mb`` in bytes (None: the reader's default, half the machine's memory)."""
        return None if self.log_memory_mb is None else int(self.log_memory_mb * MIB)

    @property
    def view_needs_token(self) -> bool:
        """Whether reads, telemetry and the 3D scene need the token (``private_view``, else beyond loopback)."""
        return not is_loopback(self.host) if self.private_view is None else self.private_view


def is_loopback(host: str) -> bool:
    """``host`` names this machine only ("localhost", 127.x.x.x, ::1)."""
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
