"""What a recorded run's measured response is compared with: its road (a sine's frequency, a
chirp's band) and the linear model's H_A, H_RS or H_TD for the run's own rig parameters and
controller (docs/physics.md §7, §19), as the response job (server.spectrumjobs) writes them.

The model: sim.bode on sim.linear's design model of the parameters stored with the run,
with Fa = −K·x for the run's controller as it started: passive K = 0; LQR its K (from its
weights, or given); skyhook Fa = −c_sky·żs, i.e. K = [0, c_sky, 0, 0]. It is the ideal
actuator's model: a voice coil's force loop and the Kalman filter of an "estimated" state
are not in it (the answer's notes say so). Other controllers (force_pid, position_pid,
open_loop) have no road response model: "model" is null there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.bode import frequency_response
from sim.errors import ParameterError
from sim.linear import design_model
from sim.params import RigConfig
from sim.scenario import scenario_from_mapping

CURVE_POINTS = 300
"""Points of the model's curve drawn under the measured ones (log-spaced)."""
CURVE_RANGE_HZ = (0.1, 100.0)
"""The curve spans at least these frequencies [Hz], like the Analysis tab's Bode plot."""


@dataclass(frozen=True)
class Road:
    """The part of a sine or chirp road the response needs."""

    kind: str
    start_s: float
    frequency_hz: float = math.nan
    f0_hz: float = math.nan
    f1_hz: float = math.nan
    amplitude_m: float = math.nan

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "start_s": self.start_s,
                               "amplitude_m": self.amplitude_m}
        if self.kind == "sine":
            out["frequency_hz"] = self.frequency_hz
        else:
            out.update(f0_hz=self.f0_hz, f1_hz=self.f1_hz)
        return out


def road_of(run: dict[str, Any]) -> Road:
    """The run's sine or chirp road; ParameterError "response" for another kind."""
    road = run["scenario"]["road"]
    kind = road.get("kind")
    if kind == "sine":
        return Road("sine", float(road.get("start_s", 0.0)),
                    frequency_hz=float(road["frequency_hz"]),
                    amplitude_m=float(road["amplitude_m"]))
    if kind == "chirp":
        return Road("chirp", float(road.get("start_s", 0.0)), f0_hz=float(road["f0_hz"]),
                    f1_hz=float(road["f1_hz"]), amplitude_m=float(road["amplitude_m"]))
    raise ParameterError("response", f"needs a sine or chirp road; run {run['id']} has a "
                         f"{kind} road")


def rig_of(run: dict[str, Any]) -> tuple[RigConfig, list[str]]:
    """The rig configuration stored with the run (GET /api/params's shape), and notes: the
    defaults, said so, when it cannot be read back."""
    stored = run.get("parameters") or {}
    try:
        values = {section: {row["name"]: row["value"] for row in rows}
                  for section, rows in stored.items()}
        return RigConfig.from_mapping(values), []
    except (ParameterError, KeyError, TypeError, AttributeError) as exc:
        return RigConfig(), [f"the run's stored parameters could not be read back ({exc}); "
                             "the model uses the default rig"]


def _gain(run: dict[str, Any], rig: RigConfig) -> tuple[str, np.ndarray | None, list[str]]:
    """(controller kind, K or None for no model, notes) of the run's controller."""
    scenario = scenario_from_mapping(run["scenario"])
    controller = scenario.controller
    notes: list[str] = []
    if controller.kind == "passive":
        K: np.ndarray | None = np.zeros(4)
    elif controller.kind == "lqr":
        K = controller.gain(rig.mechanics)
    elif controller.kind == "skyhook":
        K = np.array([0.0, controller.c_sky_Nspm, 0.0, 0.0])
    else:
        return controller.kind, None, [f"a {controller.kind} test has no road-response model"]
    if controller.kind != "passive":
        if scenario.actuator.kind != "ideal":
            notes.append(f"the model has an ideal actuator; this run's force came through "
                         f"the {scenario.actuator.kind} and its force loop")
        if controller.estimated(default=False):
            notes.append("the model feeds back the true state; this run's controller acted "
                         "on the Kalman estimate")
    changes = [e for e in run.get("events", []) if e.get("kind") == "gain_change"]
    if changes:
        notes.append(f"the gains changed during the run (first at t = {changes[0]['t']:g} s); "
                     "the model is for the gains as started")
    return controller.kind, K, notes


def model_document(run: dict[str, Any], response: str, f_hz: np.ndarray) -> dict[str, Any]:
    """{controller, K, magnitude and phase_deg at f_hz, curve {f_hz, magnitude, phase_deg},
    notes}; magnitude etc. null for a controller without a model."""
    rig, notes = rig_of(run)
    kind, K, more = _gain(run, rig)
    notes += more
    if K is None:
        return {"controller": kind, "K": None, "magnitude": None, "phase_deg": None,
                "curve": None, "notes": notes}
    loop = "passive" if kind == "passive" else "active"
    model = design_model(rig.mechanics)

    def at(f: np.ndarray) -> tuple[list[float], list[float]]:
        h = getattr(frequency_response(model, K, f), f"{loop}_{response}")
        return np.abs(h).tolist(), np.angle(h, deg=True).tolist()

    lo = min(CURVE_RANGE_HZ[0], float(np.min(f_hz)) / 2.0)
    hi = max(CURVE_RANGE_HZ[1], float(np.max(f_hz)) * 2.0)
    curve_f = np.geomspace(lo, hi, CURVE_POINTS)
    magnitude, phase = at(np.asarray(f_hz, dtype=np.float64))
    curve_mag, curve_phase = at(curve_f)
    return {"controller": kind, "K": K.tolist(), "magnitude": magnitude, "phase_deg": phase,
            "curve": {"f_hz": curve_f.tolist(), "magnitude": curve_mag,
                      "phase_deg": curve_phase},
            "notes": notes}
