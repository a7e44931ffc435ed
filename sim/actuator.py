"""The actuator of a test (docs/physics.md §9, §15): ideal force, or the voice coil with its
force loop.

    ideal       applies the demanded force exactly and at once, held over each tick
                (zero-order hold, no delay), optionally clipped to ±force_limit_N
    voice_coil  the "realistic" model of thesis ch. 6: the force PID on the measured
                load-cell force sets the MD10C duty, duty·V_supply drives the coil
                (sim.plant), the load cell is optionally low-passed (Butterworth, filter_hz)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim import validate
from sim.pid import PidGains

ACTUATOR_KINDS = ("ideal", "voice_coil")
DEFAULT_FORCE_PID = PidGains(kp=0.4, ki=40.0, kd=0.0)


@dataclass(frozen=True)
class ActuatorSpec:
    """kind, the ideal actuator's optional force clip, the coil's force PID and filter."""

    kind: str = "ideal"
    force_limit_N: float | None = None
    force_pid: PidGains = DEFAULT_FORCE_PID
    filter_hz: float | None = None

    @property
    def coil(self) -> bool:
        return self.kind == "voice_coil"

    def to_mapping(self) -> dict[str, Any]:
        if self.kind == "ideal":
            out: dict[str, Any] = {"kind": "ideal"}
            if self.force_limit_N is not None:
                out["force_limit_N"] = self.force_limit_N
            return out
        out = {"kind": "voice_coil", "force_pid": self.force_pid.to_mapping()}
        if self.filter_hz is not None:
            out["filter_hz"] = self.filter_hz
        return out


def actuator_from_mapping(values: Mapping[str, Any], control_rate_hz: float) -> ActuatorSpec:
    """Parse the scenario's "actuator" object; the filter corner must be below Nyquist."""
    f = "actuator"
    validate.mapping(f, values)
    kind = validate.choice(f"{f}.kind", values.get("kind", "ideal"), ACTUATOR_KINDS)
    if kind == "ideal":
        validate.no_unknown_keys(f, values, {"kind", "force_limit_N"})
        limit = values.get("force_limit_N")
        if limit is not None:
            limit = validate.number(f"{f}.force_limit_N", limit, 0.0, 1e5, lo_open=True)
        return ActuatorSpec("ideal", force_limit_N=limit)
    validate.no_unknown_keys(f, values, {"kind", "force_pid", "filter_hz"})
    gains = PidGains.from_mapping(values.get("force_pid", DEFAULT_FORCE_PID.to_mapping()),
                                  f"{f}.force_pid")
    corner = values.get("filter_hz")
    if corner is not None:
        corner = validate.number(f"{f}.filter_hz", corner, 0.0, 0.45 * control_rate_hz,
                                 lo_open=True)
    return ActuatorSpec("voice_coil", force_pid=gains, filter_hz=corner)
