"""The outer controllers of a test (docs/physics.md §10, §15) and how each is handed to the
compiled tick.

    passive        no actuator force (a voice coil stays in circuit, driven at 0 V)
    lqr            Fa = −K·x, x = [zsusp, żs, zt, żu]; K from a named weight set, from
                   q_rattle / q_tire / r_force, or given explicitly (docs/physics.md §6)
    skyhook        Fa = −c_sky·żs (Karnopp 1974)
    force_pid      f_cmd = a force reference waveform [N], tracked by the coil's force loop
    position_pid   tracks a suspension-deflection reference [m] by the coil voltage
    open_loop      a coil-voltage waveform [V]

LQR and skyhook take "state": "true" (the simulated state itself, the thesis's ideal) or
"estimated" (the steady-state Kalman filter of sim.estimator on the measured displacements,
accelerations and force: what a real rig can do, and what a network rig always does).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim import validate
from sim.errors import ParameterError
from sim.kernel import (
    CTRL_CSKY,
    CTRL_ESTIMATED,
    CTRL_FORCE_CLIP,
    CTRL_FORCE_REFERENCE,
    CTRL_LQR,
    CTRL_OPEN_LOOP,
    CTRL_PASSIVE,
    CTRL_POSITION_PID,
    CTRL_SKYHOOK,
    N_CTRL,
)
from sim.lqr import WEIGHT_SETS, LqrWeights, design_lqr
from sim.params import Mechanics
from sim.pid import PidGains
from sim.road import WAVEFORM_KINDS, shape_from_mapping
from sim.shape import Shape

CONTROLLER_KINDS = ("passive", "lqr", "skyhook", "force_pid", "position_pid", "open_loop")
STATE_SOURCES = ("true", "estimated")
"""What LQR and skyhook act on (module docstring)."""
# Controllers whose output is a coil voltage or a force the coil must make.
NEEDS_COIL = ("force_pid", "position_pid", "open_loop")
GAIN_LIMIT = 1e7
SKYHOOK_LIMIT_NSPM = 1e5


@dataclass(frozen=True)
class Controller:
    """One outer controller; only the fields of its kind are set."""

    kind: str
    weights_name: str | None = None
    weights: LqrWeights | None = None
    K: tuple[float, float, float, float] | None = None
    c_sky_Nspm: float = 0.0
    reference: Shape | None = None
    gains: PidGains | None = None
    state: str | None = None
    """"true", "estimated", or None (not given: true in simulation, estimated on a rig)."""

    def estimated(self, default: bool = False) -> bool:
        """Whether the controller acts on the Kalman estimate (``default`` when not given)."""
        return default if self.state is None else self.state == "estimated"

    @property
    def code(self) -> int:
        return {
            "passive": CTRL_PASSIVE,
            "lqr": CTRL_LQR,
            "skyhook": CTRL_SKYHOOK,
            "force_pid": CTRL_FORCE_REFERENCE,
            "position_pid": CTRL_POSITION_PID,
            "open_loop": CTRL_OPEN_LOOP,
        }[self.kind]

    def gain(self, mech: Mechanics) -> np.ndarray:
        """The state-feedback gain K (4,) this controller applies; zeros if it has none."""
        if self.kind != "lqr":
            return np.zeros(4)
        if self.K is not None:
            return np.array(self.K, dtype=float)
        assert self.weights is not None  # set by from_mapping for every lqr controller
        return np.array(lqr_gain(mech, self.weights), dtype=float)

    def vector(self, mech: Mechanics, force_clip_N: float, estimated: bool = False
               ) -> np.ndarray:
        """[K (4), c_sky, ideal force clip, estimated] for the compiled tick."""
        v = np.zeros(N_CTRL)
        v[0:4] = self.gain(mech)
        v[CTRL_CSKY] = self.c_sky_Nspm
        v[CTRL_FORCE_CLIP] = force_clip_N
        v[CTRL_ESTIMATED] = 1.0 if estimated else 0.0
        return v

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind}
        if self.kind == "lqr":
            if self.K is not None:
                out["K"] = list(self.K)
            elif self.weights_name is not None:
                out["weights"] = self.weights_name
            elif self.weights is not None:
                out.update(q_rattle=self.weights.q_rattle, q_tire=self.weights.q_tire,
                           r_force=self.weights.r_force)
        elif self.kind == "skyhook":
            out["c_sky_Nspm"] = self.c_sky_Nspm
        elif self.kind == "position_pid":
            assert self.gains is not None and self.reference is not None
            out["gains"] = self.gains.to_mapping()
            out["reference"] = self.reference.to_mapping()
        elif self.kind in ("force_pid", "open_loop"):
            assert self.reference is not None
            key = "reference" if self.kind == "force_pid" else "voltage"
            out[key] = self.reference.to_mapping()
        if self.state is not None:
            out["state"] = self.state
        return out


@functools.lru_cache(maxsize=256)
def lqr_gain(mech: Mechanics, weights: LqrWeights) -> tuple[float, ...]:
    """K of the LQR design for this rig and these weights, solved once and remembered (a
    sweep or a live loop asks for the same design many times)."""
    from sim.linear import design_model

    return tuple(float(g) for g in design_lqr(design_model(mech), weights).K)


def controller_from_mapping(values: Mapping[str, Any], duration_s: float) -> Controller:
    """Parse the scenario's "controller" object (docs/physics.md §15)."""
    f = "controller"
    validate.mapping(f, values)
    kind = validate.choice(f"{f}.kind", values.get("kind"), CONTROLLER_KINDS)
    if kind == "passive":
        validate.no_unknown_keys(f, values, {"kind"})
        return Controller(kind)
    if kind == "lqr":
        return _lqr_from_mapping(values)
    if kind == "skyhook":
        validate.no_unknown_keys(f, values, {"kind", "c_sky_Nspm", "state"})
        c = validate.number(f"{f}.c_sky_Nspm", values.get("c_sky_Nspm", 120.0), 0.0,
                            SKYHOOK_LIMIT_NSPM)
        return Controller(kind, c_sky_Nspm=c, state=_state(values))
    if kind == "position_pid":
        validate.no_unknown_keys(f, values, {"kind", "gains", "reference"})
        gains = PidGains.from_mapping(values.get("gains", {"kp": 600.0, "ki": 3000.0,
                                                          "kd": 20.0}), f"{f}.gains")
        ref = _waveform(values, "reference", "m", duration_s)
        return Controller(kind, gains=gains, reference=ref)
    if kind == "force_pid":
        validate.no_unknown_keys(f, values, {"kind", "reference"})
        return Controller(kind, reference=_waveform(values, "reference", "N", duration_s))
    validate.no_unknown_keys(f, values, {"kind", "voltage"})
    return Controller(kind, reference=_waveform(values, "voltage", "V", duration_s))


def _waveform(values: Mapping[str, Any], key: str, unit: str, duration_s: float) -> Shape:
    if key not in values:
        raise ParameterError(f"controller.{key}", f"is required for a {values['kind']} "
                             f"controller: a waveform ({', '.join(WAVEFORM_KINDS)}) in {unit}")
    return shape_from_mapping(values[key], field=f"controller.{key}", unit=unit,
                              duration_s=duration_s, kinds=WAVEFORM_KINDS)


def _state(values: Mapping[str, Any]) -> str | None:
    if "state" not in values:
        return None
    return validate.choice("controller.state", values["state"], STATE_SOURCES)


def _lqr_from_mapping(values: Mapping[str, Any]) -> Controller:
    controller = _lqr_gain_from_mapping(values)
    return dataclasses.replace(controller, state=_state(values))


def _lqr_gain_from_mapping(values: Mapping[str, Any]) -> Controller:
    f = "controller"
    validate.no_unknown_keys(f, values, {"kind", "weights", "q_rattle", "q_tire", "r_force",
                                         "K", "state"})
    ways = [w for w, keys in (("K", ("K",)), ("weights", ("weights",)),
                              ("q_rattle/q_tire/r_force", ("q_rattle", "q_tire", "r_force")))
            if any(k in values for k in keys)]
    if len(ways) > 1:
        raise ParameterError(f"{f}.{ways[1].split('/')[0]}", f"give one of K, weights or "
                             f"q_rattle/q_tire/r_force, not {' and '.join(ways)}")
    if "K" in values:
        raw = values["K"]
        if not isinstance(raw, list | tuple) or len(raw) != 4:
            raise ParameterError(f"{f}.K", f"must be a list of 4 gains for x = [zsusp, żs, zt, "
                                 f"żu], got {validate.shown(raw)}")
        k = [validate.number(f"{f}.K[{i}]", g, -GAIN_LIMIT, GAIN_LIMIT) for i, g in
             enumerate(raw)]
        return Controller("lqr", K=(k[0], k[1], k[2], k[3]))
    if any(name in values for name in ("q_rattle", "q_tire", "r_force")):
        named = WEIGHT_SETS["ride-moderate"]
        w = LqrWeights(
            q_rattle=validate.number(f"{f}.q_rattle", values.get("q_rattle", named[0]), 0.0,
                                     1e9),
            q_tire=validate.number(f"{f}.q_tire", values.get("q_tire", named[1]), 0.0, 1e9),
            r_force=validate.number(f"{f}.r_force", values.get("r_force", named[2]), 0.0, 1e3,
                                    lo_open=True),
        )
        return Controller("lqr", weights=w)
    name = validate.choice(f"{f}.weights", values.get("weights", "ride-moderate"),
                           tuple(WEIGHT_SETS))
    return Controller("lqr", weights_name=name, weights=LqrWeights.named(name))
