"""The thesis's tests by name (docs/physics.md §15), as scenario objects of the one JSON shape.

Roads (thesis ch. 4 and 6): a 30 cm long, 2 cm high bump at 72 km/h; a 2 mm 15 Hz sine; a
10 mm 0.5 Hz sine; each passive, with ideal LQR, and with LQR through the voice coil and its
force loop (the "realistic" model of ch. 6). Actuator tests (ch. 5): open-loop 14 V sines at
0.1 and 5 Hz; position control (step, 10 mm sines at 0.16, 1 and 5 Hz); force control (20 N
0.5 Hz sine, without and with the load-cell filter; the bump's ideal LQR force).

Besides the thesis's tests, four of 30 s (`tune-…`), long enough to tune a loop by hand on the
dashboard: each description names the gains to tune and, from TUNING_LIMITS, how far each
may go before the safety gate (sim/gate.py) finds the loop unstable, the other gains as the
preset has them. The limits were found by bisection on the gate's verdict and rounded down;
tests/sim/test_presets.py checks them against the gate.
"""

from __future__ import annotations

import copy
from functools import cache
from typing import Any

from sim import validate
from sim.errors import ParameterError

BUMP = {"kind": "bump", "height_m": 0.02, "length_m": 0.30, "speed_mps": 20.0, "start_s": 0.5}
SINE_15HZ = {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 15.0, "start_s": 0.0}
SINE_05HZ = {"kind": "sine", "amplitude_m": 0.010, "frequency_hz": 0.5, "start_s": 0.0}
FLAT = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0, "start_s": 0.0}
LQR = {"kind": "lqr", "weights": "ride-moderate"}
COIL = {"kind": "voice_coil", "force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0}, "filter_hz": 50.0}
POSITION_GAINS = {"kp": 600.0, "ki": 3000.0, "kd": 20.0}


def _scenario(name: str, road: dict[str, Any], controller: dict[str, Any],
              actuator: dict[str, Any], duration_s: float) -> dict[str, Any]:
    return {"name": name, "road": road, "controller": controller, "actuator": actuator,
            "plant": "nonlinear", "duration_s": duration_s, "control_rate_hz": 1000.0}


def _road_tests() -> list[tuple[str, dict[str, Any]]]:
    roads = [("bump", BUMP, 3.0, "30 cm long, 2 cm high bump at 72 km/h"),
             ("sine-15hz", SINE_15HZ, 2.0, "2 mm 15 Hz sine road"),
             ("sine-0.5hz", SINE_05HZ, 8.0, "10 mm 0.5 Hz sine road")]
    out = []
    for key, road, duration, words in roads:
        out.append((f"{words}, passive suspension",
                    _scenario(f"{key}-passive", road, {"kind": "passive"}, {"kind": "ideal"},
                              duration)))
        out.append((f"{words}, ideal LQR (ride-moderate), force applied exactly",
                    _scenario(f"{key}-lqr", road, LQR, {"kind": "ideal"}, duration)))
        out.append((f"{words}, LQR through the voice coil and its force PID on the load cell",
                    _scenario(f"{key}-lqr-actuator", road, LQR, COIL, duration)))
    return out


def _actuator_tests() -> list[tuple[str, dict[str, Any]]]:
    out = []
    for f, duration in ((0.1, 20.0), (5.0, 2.0)):
        volts = {"kind": "sine", "amplitude_V": 14.0, "frequency_hz": f, "start_s": 0.0}
        out.append((f"open-loop 14 V {f:g} Hz sine on the coil, flat road",
                    _scenario(f"open-loop-{f:g}hz", FLAT, {"kind": "open_loop",
                              "voltage": volts}, {"kind": "voice_coil"}, duration)))
    step = {"kind": "step", "height_m": 0.01, "start_s": 0.5, "rise_s": 0.01}
    out.append(("position control: 10 mm suspension-deflection step",
                _scenario("position-step", FLAT, {"kind": "position_pid",
                          "gains": POSITION_GAINS, "reference": step}, {"kind": "voice_coil"},
                          3.0)))
    for f, duration in ((0.16, 25.0), (1.0, 6.0), (5.0, 3.0)):
        ref = {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": f, "start_s": 0.0}
        out.append((f"position control: 10 mm {f:g} Hz sine reference",
                    _scenario(f"position-sine-{f:g}hz", FLAT, {"kind": "position_pid",
                              "gains": POSITION_GAINS, "reference": ref},
                              {"kind": "voice_coil"}, duration)))
    force = {"kind": "sine", "amplitude_N": 20.0, "frequency_hz": 0.5, "start_s": 0.0}
    out.append(("force control: 20 N 0.5 Hz sine, load cell unfiltered",
                _scenario("force-sine-0.5hz", FLAT, {"kind": "force_pid", "reference": force},
                          {"kind": "voice_coil", "force_pid": COIL["force_pid"]}, 8.0)))
    out.append(("force control: 20 N 0.5 Hz sine, load cell low-passed at 50 Hz",
                _scenario("force-sine-0.5hz-filtered", FLAT, {"kind": "force_pid",
                          "reference": force}, COIL, 8.0)))
    fast = dict(force, frequency_hz=15.0)
    out.append(("force control: 20 N 15 Hz sine, load cell low-passed at 50 Hz",
                _scenario("force-sine-15hz", FLAT, {"kind": "force_pid", "reference": fast},
                          COIL, 2.0)))
    return out


TUNE_S = 30.0
"""Duration of the tuning presets: time to type a few gains and watch each act."""
SINE_2HZ = {"kind": "sine", "amplitude_m": 0.005, "frequency_hz": 2.0, "start_s": 0.0}
"""5 mm at 2 Hz: the body resonance (1.96 Hz, `quartercar modes`), so a controller shows."""
TUNING_LIMITS: dict[str, tuple[tuple[str, str, float], ...]] = {
    "tune-force-sine-0.5hz": (("force_pid.kp", "V/N", 1.64), ("force_pid.ki", "V/(N·s)", 185.0),
                              ("force_pid.kd", "V·s/N", 0.0069)),
    "tune-position-sine-1hz": (("position_pid.kp", "V/m", 27500.0),
                               ("position_pid.ki", "V/(m·s)", 12600.0),
                               ("position_pid.kd", "V·s/m", 694.0)),
    "tune-sine-2hz-lqr-actuator": (("force_pid.kp", "V/N", 1.70),
                                   ("force_pid.ki", "V/(N·s)", 181.0),
                                   ("force_pid.kd", "V·s/N", 0.0068)),
    "tune-sine-2hz-skyhook-actuator": (("skyhook.c_sky_Nspm", "N·s/m", 16800.0),
                                       ("force_pid.kp", "V/N", 1.84),
                                       ("force_pid.ki", "V/(N·s)", 171.0),
                                       ("force_pid.kd", "V·s/N", 0.0068)),
}
"""Per tuning preset: (gain, unit, limit): the gate finds the loop stable for that gain in
[0, limit) with the others at the preset's values, on the default rig (position ki: from
0.002 up, below which the integrator's pole is within the gate's margin of the unit circle)."""


def _limits(name: str) -> str:
    return ", ".join(f"{gain.split('.')[1].removesuffix('_Nspm')} < {limit:g} {unit}"
                     for gain, unit, limit in TUNING_LIMITS[name])


def _tuning_tests() -> list[tuple[str, dict[str, Any]]]:
    force = {"kind": "sine", "amplitude_N": 20.0, "frequency_hz": 0.5, "start_s": 0.0}
    ref = {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 1.0, "start_s": 0.0}
    skyhook = {"kind": "skyhook", "c_sky_Nspm": 300.0}
    tests = [
        ("tune-force-sine-0.5hz", "force control, 20 N 0.5 Hz sine, load cell low-passed at "
         "50 Hz: tune the force loop (kp 0.4, ki 40, kd 0) and watch Fa follow its reference",
         _scenario("tune-force-sine-0.5hz", FLAT, {"kind": "force_pid", "reference": force},
                   COIL, TUNE_S)),
        ("tune-position-sine-1hz", "position control, 10 mm 1 Hz sine reference: tune the "
         "position loop (kp 600, ki 3000, kd 20) and watch zsusp follow zsusp_ref",
         _scenario("tune-position-sine-1hz", FLAT, {"kind": "position_pid",
                   "gains": POSITION_GAINS, "reference": ref}, {"kind": "voice_coil"}, TUNE_S)),
        ("tune-sine-2hz-lqr-actuator", "5 mm 2 Hz sine road (the body resonance), LQR "
         "(ride-moderate) through the voice coil: tune its force loop (kp 0.4, ki 40, kd 0) or "
         "pick another LQR weight set, and watch the body acceleration and Fa",
         _scenario("tune-sine-2hz-lqr-actuator", SINE_2HZ, LQR, COIL, TUNE_S)),
        ("tune-sine-2hz-skyhook-actuator", "5 mm 2 Hz sine road (the body resonance), skyhook "
         "through the voice coil: tune c_sky (300 N·s/m; 1500 cuts the rms body acceleration "
         "to about a quarter of passive) or the force loop, and watch the body acceleration",
         _scenario("tune-sine-2hz-skyhook-actuator", SINE_2HZ, skyhook, COIL, TUNE_S)),
    ]
    return [(f"{TUNE_S:g} s for tuning by hand: {words}; stable by the safety gate, one gain "
             f"changed at a time, for {_limits(name)}", scenario)
            for name, words, scenario in tests]


@cache
def _bump_lqr_force() -> dict[str, Any]:
    """The force the ideal LQR demands on the bump, as a samples waveform (0.4-1.5 s)."""
    from sim.scenario import scenario_from_mapping
    from sim.simulator import simulate

    base = _scenario("bump-lqr", BUMP, LQR, {"kind": "ideal"}, 1.5)
    trace, _ = simulate(scenario_from_mapping(base))
    t = trace.column("t")
    keep = t >= 0.4
    return {"kind": "samples", "t_s": [round(float(v), 6) for v in t[keep]],
            "values_N": [round(float(v), 4) for v in trace.column("f_cmd")[keep]]}


@cache
def _catalogue() -> tuple[tuple[str, str, dict[str, Any]], ...]:
    rows = [(s["name"], words, s) for words, s in _road_tests() + _actuator_tests()]
    tracking = _scenario("force-track-bump-lqr", FLAT, {"kind": "force_pid",
                         "reference": _bump_lqr_force()}, COIL, 2.0)
    rows.append(("force-track-bump-lqr",
                 "force control: the coil tracks the ideal LQR force of the bump test", tracking))
    rows += [(s["name"], words, s) for words, s in _tuning_tests()]
    return tuple(rows)


def presets() -> list[dict[str, Any]]:
    """Every preset as {name, description, scenario} (a fresh copy each call)."""
    return [{"name": n, "description": d, "scenario": copy.deepcopy(s)}
            for n, d, s in _catalogue()]


def preset(name: str) -> dict[str, Any]:
    """The scenario object of one preset; unknown names list the known ones."""
    for n, _, s in _catalogue():
        if n == name:
            return copy.deepcopy(s)
    names = ", ".join(n for n, _, _ in _catalogue())
    raise ParameterError("preset", f"must be one of {names}, got {validate.shown(name)}")
