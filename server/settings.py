"""Every setting of the rig server, in one class (environment prefix QUARTERCAR_).

    QUARTERCAR_HOST=127.0.0.1  QUARTERCAR_PORT=8000  QUARTERCAR_DATA=./data
    QUARTERCAR_RIG=sim  QUARTERCAR_RIG_FILE=rig.toml  QUARTERCAR_TOKEN=…

The server binds 127.0.0.1 by default and refuses any other address unless an operator token
is set (SPEC 10): a rig on a network must not take commands from anyone who can reach it.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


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
    token: str | None = Field(None, min_length=16,
                              description="operator token; required off loopback")
    pace: Literal["realtime", "fast"] = Field("realtime", description="default pace of runs")
    frame_interval_s: float = Field(0.025, gt=0.0, le=0.05,
                                    description="stream frame period (>= 20 frames/s)")
    client_queue_frames: int = Field(64, ge=2, le=10000,
                                     description="frames a slow client may lag before loss")
    stats_interval_s: float = Field(0.5, gt=0.0, le=10.0, description="stats message period")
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

    @model_validator(mode="after")
    def _no_public_bind_without_token(self) -> Settings:
        if not is_loopback(self.host) and not self.token:
            raise ValueError(
                f"refusing to bind {self.host}: a non-loopback address needs an operator "
                "token (--token or QUARTERCAR_TOKEN, at least 16 characters)"
            )
        return self
