"""A test (scenario): the one JSON shape of docs/physics.md §15, shared by the CLI, REST and
the presets.

    {"name": "bump-lqr-actuator",
     "road": {"kind": "bump", "height_m": 0.02, ...},
     "controller": {"kind": "lqr", "weights": "ride-moderate"},
     "actuator": {"kind": "voice_coil", "force_pid": {"kp": 0.4, "ki": 40, "kd": 0},
                  "filter_hz": 50},
     "plant": "nonlinear", "duration_s": 3.0, "control_rate_hz": 1000,
     "physics_step_s": 0.0005, "seed": 0}

physics_step_s is the largest RK4 step: each control tick is split into
ceil(T/physics_step_s) equal substeps. Left out, it is 1 ms with the ideal actuator (one RK4
step per 1 kHz tick: within 0.5 % of peak of a tight-tolerance solution on the thesis's
tests, worst 0.4 % on the bump's acceleration, see tests/sim/test_simulator.py) and
0.25 ms with the voice coil, a third of the default coil's electrical time constant
L/R = 0.75 ms (set it smaller for a faster coil).
seed makes the sensor noise reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sim import validate
from sim.actuator import ActuatorSpec, actuator_from_mapping
from sim.controller import NEEDS_COIL, Controller, controller_from_mapping
from sim.errors import ParameterError
from sim.road import shape_from_mapping
from sim.shape import Shape

PLANTS = ("nonlinear", "linear")
MAX_DURATION_S = 3600.0
MAX_TICKS = 20_000_000
MAX_NAME_CHARS = 200
DEFAULT_STEP_S = 1e-3
COIL_STEP_S = 2.5e-4  # a third of L/R = 0.75 ms of the default coil
KEYS = {"name", "road", "controller", "actuator", "plant", "duration_s", "control_rate_hz",
        "physics_step_s", "seed"}


@dataclass(frozen=True)
class Scenario:
    """A validated test; build it with `scenario_from_mapping`."""

    name: str
    road: Shape
    controller: Controller
    actuator: ActuatorSpec
    plant: str = "nonlinear"
    duration_s: float = 3.0
    control_rate_hz: float = 1000.0
    physics_step_s: float = DEFAULT_STEP_S
    seed: int = 0

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def ticks(self) -> int:
        """Rows of the trace: t = 0, T, …, up to but not past duration_s."""
        return math.floor(self.duration_s * self.control_rate_hz + 1e-9) + 1

    @property
    def substeps(self) -> int:
        return max(1, math.ceil(self.period_s / self.physics_step_s - 1e-9))

    def to_mapping(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "road": self.road.to_mapping(),
            "controller": self.controller.to_mapping(),
            "actuator": self.actuator.to_mapping(),
            "plant": self.plant,
            "duration_s": self.duration_s,
            "control_rate_hz": self.control_rate_hz,
            "physics_step_s": self.physics_step_s,
            "seed": self.seed,
        }


def scenario_from_mapping(values: Mapping[str, Any]) -> Scenario:
    """Validate a scenario object; every error names its dotted field and the accepted range."""
    validate.mapping("scenario", values)
    validate.no_unknown_keys("", values, KEYS)
    name = validate.text("name", values.get("name", "test"), MAX_NAME_CHARS)
    duration = validate.number("duration_s", values.get("duration_s", 3.0), 0.0,
                               MAX_DURATION_S, lo_open=True)
    rate = validate.number("control_rate_hz", values.get("control_rate_hz", 1000.0), 10.0,
                           20000.0)
    if duration * rate > MAX_TICKS:
        raise ParameterError("duration_s", f"must be <= {MAX_TICKS / rate:g} s at "
                             f"control_rate_hz {rate:g} (at most {MAX_TICKS} ticks), "
                             f"got {duration:g}")
    step = validate.number("physics_step_s", values.get("physics_step_s", DEFAULT_STEP_S),
                           1e-6, 1e-2)
    seed = validate.integer("seed", values.get("seed", 0), 0, 2**62)
    plant = validate.choice("plant", values.get("plant", "nonlinear"), PLANTS)
    road = shape_from_mapping(values.get("road", {"kind": "bump"}), field="road", unit="m",
                              duration_s=duration)
    controller = controller_from_mapping(values.get("controller", {"kind": "passive"}),
                                         duration)
    actuator = actuator_from_mapping(values.get("actuator", {"kind": "ideal"}), rate)
    if "physics_step_s" not in values and actuator.coil:
        step = COIL_STEP_S
    if controller.kind in NEEDS_COIL and not actuator.coil:
        raise ParameterError("actuator.kind", f"must be voice_coil for a {controller.kind} "
                             f"controller (it drives the coil voltage), got {actuator.kind!r}")
    return Scenario(name=name, road=road, controller=controller, actuator=actuator,
                    plant=plant, duration_s=duration, control_rate_hz=rate,
                    physics_step_s=step, seed=seed)
