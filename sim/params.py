"""Rig parameters: mechanics (docs/physics.md §2), actuator and sensors (docs/physics.md §9),
limits (docs/safety.md).

Every coefficient of the equations is a named field with its unit in the name; each field
carries its unit, accepted range, source and a line of meaning in its metadata, so that the
validation, the rig-file loader and ``GET /api/params`` are all driven by the same table.

Sources: "thesis" (Table 3.1, eqs 3.2-3.4), "confirmed" (a manufacturer's or standard's
document), "secondary" (quoted by others), "estimate" (derived here, no datasheet value).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Self

from sim import validate
from sim.errors import ParameterError


def _p(
    default: float,
    unit: str,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    source: str = "thesis",
) -> Any:
    meta = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "source": source}
    return field(default=default, metadata=meta)


class _Validated:
    """Mixin: check every float field against its metadata range after construction."""

    def __post_init__(self) -> None:
        section = getattr(self, "SECTION", "")
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            name = validate.join(section, f.name)
            if f.metadata.get("kind") == "bool":
                validate.boolean(name, value)
                continue
            x = validate.number(
                name, value, f.metadata["lo"], f.metadata["hi"], lo_open=f.metadata["lo_open"]
            )
            object.__setattr__(self, f.name, x)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> Self:
        """Build from a mapping of field names; unknown names and wrong types are refused."""
        section = getattr(cls, "SECTION", "")
        validate.mapping(section, values)
        known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        validate.no_unknown_keys(section, values, known)
        return cls(**values)

    def describe(self) -> list[dict[str, Any]]:
        """One row per field: name, value, unit, source, meaning (for /api/params and docs)."""
        rows = []
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            rows.append(
                {
                    "name": f.name,
                    "value": getattr(self, f.name),
                    "unit": f.metadata.get("unit", ""),
                    "source": f.metadata.get("source", ""),
                    "doc": f.metadata.get("doc", ""),
                }
            )
        return rows


@dataclass(frozen=True)
class Mechanics(_Validated):
    """Masses, springs, damper and rail friction of the rig (thesis Table 3.1, eqs 3.1-3.4).

    Nonlinear laws, with sigmoid(a, v) = 2/(1 + e^(−a·v)) − 1 = tanh(a·v/2):
        Fd(v)  = damper_coulomb_N·sigmoid(damper_slope, v) + damper_viscous·v        (eq 3.4)
        Ff2(v) = sprung_friction_coulomb_N·sigmoid(.., v) + drag·v²·sign(v)          (eq 3.3)
        Ff1(v) = unsprung_friction_coulomb_N·sigmoid(.., v) + drag·v²·sign(v)        (eq 3.2)
    The linear design model replaces them by bs·v, b1·żs, b2·żu and adds tire damping bt.
    """

    SECTION = "rig"

    sprung_mass_kg: float = _p(7.088, "kg", "sprung mass ms", lo=0.0, hi=1e4, lo_open=True)
    unsprung_mass_kg: float = _p(2.305, "kg", "unsprung mass mu", lo=0.0, hi=1e4, lo_open=True)
    suspension_stiffness_N_per_m: float = _p(
        1157.25, "N/m", "suspension stiffness ks (two springs in series, eq 3.1)",
        lo=0.0, hi=1e7, lo_open=True,
    )
    tire_stiffness_N_per_m: float = _p(
        16618.0, "N/m", "tire stiffness kt", lo=0.0, hi=1e8, lo_open=True
    )
    gravity_m_per_s2: float = _p(9.81, "m/s²", "gravitational acceleration g", lo=0.0, hi=100.0)
    damper_coulomb_N: float = _p(10.5, "N", "damper sigmoid level (eq 3.4)", lo=0.0, hi=1e4)
    damper_slope_s_per_m: float = _p(
        100.0, "s/m", "damper sigmoid slope a in 2/(1+e^(−a·v))−1 (eq 3.4)", lo=0.0, hi=1e5
    )
    damper_viscous_Ns_per_m: float = _p(
        25.0, "N·s/m", "damper viscous term (eq 3.4)", lo=0.0, hi=1e5
    )
    sprung_friction_coulomb_N: float = _p(
        8.0, "N", "sprung-mass rail Coulomb level (eq 3.3)", lo=0.0, hi=1e4
    )
    sprung_friction_slope_s_per_m: float = _p(
        10.0, "s/m", "sprung-mass rail friction sigmoid slope (eq 3.3)", lo=0.0, hi=1e5
    )
    sprung_friction_drag_Ns2_per_m2: float = _p(
        1.25, "N·s²/m²", "sprung-mass rail drag v²·sign(v) (eq 3.3)", lo=0.0, hi=1e4
    )
    unsprung_friction_coulomb_N: float = _p(
        5.0, "N", "unsprung-mass rail Coulomb level (eq 3.2)", lo=0.0, hi=1e4
    )
    unsprung_friction_slope_s_per_m: float = _p(
        10.0, "s/m", "unsprung-mass rail friction sigmoid slope (eq 3.2)", lo=0.0, hi=1e5
    )
    unsprung_friction_drag_Ns2_per_m2: float = _p(
        1.25, "N·s²/m²", "unsprung-mass rail drag v²·sign(v) (eq 3.2)", lo=0.0, hi=1e4
    )
    linear_damping_Ns_per_m: float = _p(
        25.0, "N·s/m", "bs of the linear design model (eqs 3.12, 3.14)", lo=0.0, hi=1e5
    )
    linear_sprung_friction_Ns_per_m: float = _p(
        0.0, "N·s/m", "b1 of the linear design model", lo=0.0, hi=1e5
    )
    linear_unsprung_friction_Ns_per_m: float = _p(
        0.0, "N·s/m", "b2 of the linear design model", lo=0.0, hi=1e5
    )
    tire_damping_Ns_per_m: float = _p(
        0.0, "N·s/m", "bt, tire damping of the linear design model (eq 3.6)", lo=0.0, hi=1e5
    )
    tire_liftoff: bool = field(
        default=False,
        metadata={"kind": "bool", "unit": "", "source": "option",
                  "doc": "one-sided tire: the tire force never pulls (docs/physics.md §2)"},
    )

    @property
    def static_suspension_deflection_m(self) -> float:
        """zsusp0 = ms·g/ks (docs/physics.md §3)."""
        return self.sprung_mass_kg * self.gravity_m_per_s2 / self.suspension_stiffness_N_per_m

    @property
    def static_tire_deflection_m(self) -> float:
        """zt0 = (ms + mu)·g/kt (docs/physics.md §3)."""
        return self.static_tire_load_N / self.tire_stiffness_N_per_m

    @property
    def static_tire_load_N(self) -> float:
        """(ms + mu)·g, the tire load at rest on a flat road."""
        return (self.sprung_mass_kg + self.unsprung_mass_kg) * self.gravity_m_per_s2


@dataclass(frozen=True)
class Actuator(_Validated):
    """Voice coil LVCM-051-089-01 and MD10C driver (docs/physics.md §9). Coil values are estimates.

        v_coil = duty·V_supply,  duty ∈ [−1, 1]              (sign-magnitude PWM)
        v_coil = R·i + L·di/dt + Ke·(żs − żu),  Fa = Kf·i
    """

    SECTION = "actuator"

    force_constant_N_per_A: float = _p(
        10.0, "N/A", "coil force constant Kf", lo=0.0, hi=1e4, lo_open=True, source="estimate"
    )
    back_emf_V_s_per_m: float = _p(
        10.0, "V·s/m", "coil back-EMF constant Ke", lo=0.0, hi=1e4, source="estimate"
    )
    coil_resistance_ohm: float = _p(
        4.0, "Ω", "coil resistance R", lo=0.0, hi=1e4, lo_open=True, source="estimate"
    )
    coil_inductance_H: float = _p(
        0.003, "H", "coil inductance L", lo=0.0, hi=10.0, lo_open=True, source="estimate"
    )
    stroke_m: float = _p(
        0.0125, "m", "coil stroke (± from mid-travel); shown, not enforced: the travel "
        "limit trips", lo=0.0, hi=1.0, lo_open=True,
        source="estimate",
    )
    supply_voltage_V: float = _p(
        14.0, "V", "MD10C supply V_supply", lo=0.0, hi=30.0, lo_open=True, source="thesis"
    )


@dataclass(frozen=True)
class Sensors(_Validated):
    """Load cell LCCA-250 + AD620 + 16-bit ADC; RC13 transducers; ±2 g accelerometers
    (docs/physics.md §9).

    Load-cell chain:  u_adc = F·(sensitivity·excitation/capacity)·G,  G = 1 + 49.4 kΩ/RG,
    plus white noise and mains pick-up, quantised to the ADC's LSB = 2·range/2^bits.
    """

    SECTION = "sensors"

    load_cell_capacity_N: float = _p(
        1112.0, "N", "load cell rated capacity (250 lbf)", lo=0.0, hi=1e6, lo_open=True,
        source="secondary",
    )
    load_cell_sensitivity_mV_per_V: float = _p(
        3.0, "mV/V", "load cell full-scale output per volt of excitation", lo=0.0, hi=100.0,
        lo_open=True, source="secondary",
    )
    load_cell_excitation_V: float = _p(
        10.0, "V", "load cell bridge excitation", lo=0.0, hi=30.0, lo_open=True,
        source="secondary",
    )
    amplifier_gain_resistor_ohm: float = _p(
        499.0, "Ω", "AD620 gain resistor RG (G = 1 + 49.4 kΩ/RG)", lo=0.0, hi=1e7,
        lo_open=True, source="estimate",
    )
    load_cell_noise_N: float = _p(
        0.2, "N", "white noise on the measured force (RMS)", lo=0.0, hi=1e4, source="estimate"
    )
    mains_pickup_N: float = _p(
        1.5, "N", "mains pick-up amplitude on the measured force", lo=0.0, hi=1e4,
        source="estimate",
    )
    mains_frequency_hz: float = _p(
        60.0, "Hz", "mains frequency (Canada: 60 Hz)", lo=0.0, hi=1000.0, lo_open=True,
        source="thesis",
    )
    adc_bits: float = _p(16.0, "bit", "ADC resolution (TS-ADC16)", lo=1.0, hi=32.0,
                         source="confirmed")
    adc_range_V: float = _p(
        10.0, "V", "ADC bipolar range ±V (one range for all channels)", lo=0.0, hi=100.0,
        lo_open=True, source="confirmed",
    )
    transducer_range_m: float = _p(
        0.075, "m", "RC13 displacement transducer range", lo=0.0, hi=10.0, lo_open=True,
        source="secondary",
    )
    transducer_excitation_V: float = _p(
        10.0, "V", "transducer excitation (ratiometric output 0..V)", lo=0.0, hi=30.0,
        lo_open=True, source="estimate",
    )
    transducer_noise_m: float = _p(
        2e-5, "m", "white noise on measured displacements (RMS)", lo=0.0, hi=1.0,
        source="estimate",
    )
    accelerometer_range_m_per_s2: float = _p(
        19.62, "m/s²", "accelerometer range ±2 g", lo=0.0, hi=1e5, lo_open=True,
        source="secondary",
    )
    accelerometer_sensitivity_V_per_m_per_s2: float = _p(
        0.2039, "V/(m/s²)", "accelerometer output, 2000 mV/g", lo=0.0, hi=100.0, lo_open=True,
        source="secondary",
    )
    accelerometer_noise_m_per_s2: float = _p(
        0.02, "m/s²", "white noise on measured accelerations (RMS)", lo=0.0, hi=1e3,
        source="estimate",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.adc_bits != int(self.adc_bits):
            raise ParameterError("sensors.adc_bits", f"must be a whole number of bits from 1 "
                                 f"to 32, got {self.adc_bits:g}")

    @property
    def amplifier_gain(self) -> float:
        """AD620: G = 1 + 49.4 kΩ/RG."""
        return 1.0 + 49400.0 / self.amplifier_gain_resistor_ohm

    @property
    def load_cell_V_per_N(self) -> float:
        """Volts at the ADC per newton: sensitivity·excitation/capacity·G."""
        bridge = self.load_cell_sensitivity_mV_per_V * 1e-3 * self.load_cell_excitation_V
        return bridge / self.load_cell_capacity_N * self.amplifier_gain

    @property
    def adc_lsb_V(self) -> float:
        """One ADC count over the bipolar range: 2·range/2^bits."""
        return 2.0 * self.adc_range_V / math.pow(2.0, self.adc_bits)


@dataclass(frozen=True)
class Limits(_Validated):
    """Safety limits (docs/safety.md): a breach trips the run, actuator to zero."""

    SECTION = "limits"

    force_limit_N: float = _p(
        400.0, "N", "largest applied actuator force", lo=0.0, hi=1e5,
        lo_open=True, source="estimate",
    )
    coil_voltage_limit_V: float = _p(
        30.0, "V", "largest coil voltage", lo=0.0, hi=1e3, lo_open=True, source="estimate"
    )
    coil_current_limit_A: float = _p(
        13.0, "A", "largest coil current (MD10C continuous 13 A)", lo=0.0, hi=1e3,
        lo_open=True, source="secondary",
    )
    suspension_travel_limit_m: float = _p(
        0.0375, "m", "largest |zsusp| from static equilibrium (half the 75 mm transducer)",
        lo=0.0, hi=1.0, lo_open=True, source="estimate",
    )


@dataclass(frozen=True)
class Link(_Validated):
    """The network rig's link (docs/rig-protocol.md): both watchdogs, the handshake, and the
    limits of the link's quality (server.linkhealth, docs/safety.md §Link quality)."""

    SECTION = "link"

    server_watchdog_ms: float = _p(
        50.0, "ms", "the server fails a run when no sample arrives for this long after a "
        "command (the development VM delays an agent's answer by up to ~10 ms at times)",
        lo=2.0,
        hi=1000.0, source="estimate",
    )
    agent_watchdog_ms: float = _p(
        50.0, "ms", "sent in every command: the agent zeroes duty and disables the driver "
        "when no command arrives for this long", lo=1.0, hi=1000.0, source="estimate",
    )
    handshake_timeout_s: float = _p(
        1.0, "s", "how long a run start waits for the agent's hello and first sample",
        lo=0.0, hi=30.0, lo_open=True, source="estimate",
    )
    max_rtt_ms: float = _p(
        20.0, "ms", "the server refuses a run, or trips it, when the link's median round "
        "trip (at the start, or over the last window_s) exceeds this; a command not answered "
        "within it counts as lost (loopback and a LAN answer in well under 1 ms)",
        lo=0.0, hi=1000.0, lo_open=True, source="estimate",
    )
    max_loss_fraction: float = _p(
        0.2, "1", "the server trips a run when more than this fraction of the commands of "
        "the last window_s got no answer (losing 5 % each way loses about 10 %)",
        lo=0.0, hi=1.0, lo_open=True, source="estimate",
    )
    window_s: float = _p(
        1.0, "s", "the sliding window of the round-trip and loss figures; no link trip "
        "before half of it has passed", lo=0.01, hi=60.0, source="estimate",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.window_s * 1e3 < 2.0 * self.max_rtt_ms:
            raise ParameterError("link.window_s", f"must be at least twice link.max_rtt_ms "
                                 f"({2e-3 * self.max_rtt_ms:g} s: loss is judged on commands "
                                 f"older than max_rtt_ms), got {self.window_s:g}")


@dataclass(frozen=True)
class RigConfig:
    """Everything a rig file can set: [rig], [actuator], [sensors], [limits], [link]."""

    mechanics: Mechanics = field(default_factory=Mechanics)
    actuator: Actuator = field(default_factory=Actuator)
    sensors: Sensors = field(default_factory=Sensors)
    limits: Limits = field(default_factory=Limits)
    link: Link = field(default_factory=Link)

    SECTIONS = ("rig", "actuator", "sensors", "limits", "link")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> RigConfig:
        """Build from a parsed rig file: {"rig": {...}, "actuator": {...}, ...}.

        Any field left out keeps its default; an unknown section or field is refused.
        """
        validate.mapping("", values)
        unknown = sorted(set(values) - set(cls.SECTIONS))
        if unknown:
            raise ParameterError(
                unknown[0], f"is not a rig-file section; sections: {', '.join(cls.SECTIONS)}"
            )
        return cls(
            mechanics=Mechanics.from_mapping(values.get("rig", {})),
            actuator=Actuator.from_mapping(values.get("actuator", {})),
            sensors=Sensors.from_mapping(values.get("sensors", {})),
            limits=Limits.from_mapping(values.get("limits", {})),
            link=Link.from_mapping(values.get("link", {})),
        )

    def describe(self) -> dict[str, list[dict[str, Any]]]:
        """Every parameter with value, unit, source and meaning, by section."""
        return {
            "rig": self.mechanics.describe(),
            "actuator": self.actuator.describe(),
            "sensors": self.sensors.describe(),
            "limits": self.limits.describe(),
            "link": self.link.describe(),
        }
