"""The base of every time signal of a scenario (a road, a reference, a voltage) and its units.

A shape's amplitude unit is a parameter: "m" (a road zr(t) or a position reference), "N" (a
force reference) or "V" (a coil voltage) (docs/physics.md §8). In a scenario the amplitude
keys carry the unit (``height_m``, ``amplitude_N``, ``values_V``; the points of a road are
``zr_m``); time and space fields are SI (``start_s``, ``length_m``, ``speed_mps``,
``frequency_hz``). In the dataclasses the amplitude fields are ``height``, ``amplitude`` and
``values``, in the unit named by the shape's ``unit`` field (`scenario_key` maps them).
"""

from __future__ import annotations

import abc
import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.signalprogram import SignalProgram

Array = npt.NDArray[np.float64]

AMPLITUDE_LIMITS = {"m": 1.0, "N": 1e4, "V": 100.0}  # largest |amplitude| per unit
MAX_TIME_S = 1e5
MAX_SPEED_MPS = 100.0
MAX_FREQUENCY_HZ = 500.0
MAX_SAMPLES = 200_000


def as_times(t: npt.ArrayLike) -> Array:
    """Times [s] as a float64 array."""
    return np.asarray(t, dtype=np.float64)

def scenario_key(name: str, unit: str) -> str:
    """Scenario key of a dataclass field: amplitude fields take the unit as a suffix."""
    if name in ("height", "amplitude"):
        return f"{name}_{unit}"
    if name == "values":
        return "zr_m" if unit == "m" else f"values_{unit}"
    return name

@dataclass(frozen=True, kw_only=True)
class Shape(abc.ABC):
    """A time signal; ``unit`` ("m", "N" or "V") is the unit of its amplitude fields."""

    kind: ClassVar[str] = ""
    CONTEXT: ClassVar[tuple[str, ...]] = ()  # fields taken from the run, not the mapping

    unit: str = "m"

    def __post_init__(self) -> None:
        validate.choice("unit", self.unit, tuple(AMPLITUDE_LIMITS))
        self._check()

    @abc.abstractmethod
    def _check(self) -> None:
        """Validate and normalise the fields (ParameterError names the scenario key)."""

    @abc.abstractmethod
    def compile(self) -> SignalProgram:
        """The program ``signal_at`` evaluates."""

    @abc.abstractmethod
    def evaluate(self, t: npt.ArrayLike) -> tuple[Array, Array]:
        """Value and d/dt at the times t [s], vectorised; agrees with ``signal_at``."""

    def to_mapping(self) -> dict[str, Any]:
        """The scenario object of this shape; ``shape_from_mapping`` rebuilds it."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in dataclasses.fields(self):
            if f.name == "unit" or f.name in self.CONTEXT:
                continue
            value = getattr(self, f.name)
            key = scenario_key(f.name, self.unit)
            out[key] = list(value) if isinstance(value, tuple) else value
        return out

    def _number(self, name: str, lo: float, hi: float, *, lo_open: bool = False) -> float:
        x = validate.number(scenario_key(name, self.unit), getattr(self, name), lo, hi,
                            lo_open=lo_open)
        object.__setattr__(self, name, x)
        return x

    def _amplitude(self, name: str) -> float:
        limit = AMPLITUDE_LIMITS[self.unit]
        return self._number(name, -limit, limit)
