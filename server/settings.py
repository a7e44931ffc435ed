"""Every setting of the rig server, in one class (environment prefix QUARTERCAR_).

    QUARTERCAR_HOST=127.0.0.1  QUARTERCAR_PORT=8000  QUARTERCAR_DATA=./data
    QUARTERCAR_RIG=sim  QUARTERCAR_RIG_FILE=rig.toml  QUARTERCAR_RIG_KEY_FILE=rig.key
    QUARTERCAR_TOKEN=…
    QUARTERCAR_ALLOWED_HOSTS=rig.lab,10.0.0.5  QUARTERCAR_ALLOWED_ORIGINS=https://rig.lab

The server binds 127.0.0.1 by default and refuses any other address unless an operator token
is set (docs/safety.md §Web origins, hosts and tokens): a rig on a network must not take
commands from anyone who can reach it.
Lists (allowed_hosts, allowed_origins) come from the environment comma-separated.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and "localhost"."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """The server's configuration; overridable per test by passing values."""

    model_config = SettingsConfigDict(env_prefix="QUARTERCAR_", extra="forbid")

    host: str = Field("127.0.0.1", description="address to bind; not loopback needs a token")
    port: int = Field(8000, ge=0, le=65535, description="TCP port (0: any free port)")
    data: Path = Field(Path("data"), description="data folder: the SQLite run store")
    rig: str = Field("sim", description="'sim' (the simulator) or udp://HOST:PORT")
    rig_file: Path | None = Field(None, description="TOML rig file overriding parameters")
    rig_key_file: Path | None = Field(
        None, description="the rig key shared with the agent (unset: the default key file, "
        "made on first use, wire.rigkey)")
    token: str | None = Field(None, min_length=16,
                              description="operator token; required off loopback")
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        [], description="Host names served besides 127.0.0.1, localhost, [::1] and the bound "
                        "address (docs/safety.md §Web origins)")
    allowed_origins: Annotated[list[str], NoDecode] = Field(
        [], description="origins (scheme://host[:port]) whose pages may change state besides "
                        "the server's own")
    pace: Literal["realtime", "fast"] = Field("realtime", description="default pace of runs")
    frame_interval_s: float = Field(0.025, gt=0.0, le=0.05,
                                    description="stream frame period (>= 20 frames/s)")
    client_queue_frames: int = Field(64, ge=2, le=10000,
                                     description="frames a slow client may lag before loss")
    stats_interval_s: float = Field(0.5, gt=0.0, le=10.0, description="stats message period")
    analysis_workers: int = Field(1, ge=1, le=8,
                                  description="worker processes of the analysis routes")
    analysis_queue: int = Field(4, ge=0, le=256,
                                description="analysis requests that may wait for a worker "
                                            "(beyond: 503)")
    bode_max_points: int = Field(20000, ge=2, le=100000,
                                 description="largest GET /api/bode points (beyond: 422)")
    stream_messages_per_s: float = Field(20.0, gt=0.0, le=1000.0,
                                         description="messages a stream client may send a "
                                                     "second (beyond: ignored)")
    stream_message_burst: int = Field(40, ge=1, le=10000,
                                      description="messages a stream client may send at once")
    max_run_samples: int = Field(600_000, ge=1, le=20_000_000,
                                 description="cap on a run's duration_s x control_rate_hz "
                                             "(10 min at 1 kHz); beyond: 422")
    loop_spare: bool = Field(True, description="keep a warm spare loop process, so that a "
                                               "dead one is replaced at once")
    storage_stall_s: float = Field(3.0, gt=0.0, le=60.0,
                                   description="a store write not done after this long is a "
                                               "storage failure: the run trips")

    @field_validator("rig")
    @classmethod
    def _known_rig(cls, value: str) -> str:
        if value != "sim":
            from server.riglink import parse_rig_url

            parse_rig_url(value)  # ValueError naming the accepted form
        return value

    @field_validator("allowed_hosts", "allowed_origins", mode="before")
    @classmethod
    def _comma_separated(cls, value: object) -> object:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @field_validator("allowed_hosts")
    @classmethod
    def _host_names(cls, value: list[str]) -> list[str]:
        from server.origin import normalise_host

        return [normalise_host(h) for h in value]  # ValueError naming the entry

    @field_validator("allowed_origins")
    @classmethod
    def _origins(cls, value: list[str]) -> list[str]:
        from server.origin import parse_origin

        for origin in value:
            parse_origin(origin)  # ValueError naming the entry
        return value

    @field_validator("token")
    @classmethod
    def _sendable_token(cls, value: str | None) -> str | None:
        from server.auth import token_problem

        problem = None if value is None else token_problem(value)
        if problem:
            raise ValueError(problem)
        return value

    @model_validator(mode="after")
    def _no_public_bind_without_token(self) -> Settings:
        if not is_loopback(self.host) and not self.token:
            raise ValueError(
                f"refusing to bind {self.host}: a non-loopback address needs an operator "
                "token (--token or QUARTERCAR_TOKEN, at least 16 characters)"
            )
        return self
