"""A virtual rig: the nonlinear rig, its voice coil and its sensors, driven like hardware.

What a rig agent (`quartercar agent --virtual`) puts behind the qcr1 protocol: the same
physics as `sim.kernel` (sim.plant's equations and RK4 step, the coil driven by a held
voltage) and the same sensor models (sim.sensors), but advanced by whatever time passed
between two commands instead of one control tick:

    advance(dt, road)   integrate [t, t + dt] with the coil voltage held (zero-order hold, as
                        the MD10C holds its duty), the road ramping linearly from its last
                        setpoint to `road` (żr = Δzr/dt), in RK4 steps of at most MAX_STEP_S;
    drive(v, enabled)   the coil voltage from now on; disabled, the driver is open and the
                        coil current is 0 at once (as sim.kernel does on an e-stop);
    read(t)             the five channels of sim.calibration.RIG_CHANNELS as ADC counts: load
                        cell (force Kf·i, noise, mains pick-up at time t), the two transducers,
                        the two accelerometers (ẍ with the force acting now).

Noise comes from a seeded generator (sim.sensors), so two virtual rigs with the same seed and
the same commands read the same counts.
"""

from __future__ import annotations

import math

import numpy as np

from sim.calibration import Calibration
from sim.jit import kernel
from sim.params import RigConfig
from sim.plant import (
    KF,
    N_STATE,
    PLANT_NONLINEAR,
    coil_vector,
    derivatives,
    mechanics_vector,
    rk4_step,
    state_of,
)
from sim.sensors import (
    gauss_table,
    measure_acceleration,
    measure_displacement,
    measure_force,
    new_rng,
    normals5,
    sensor_vector,
)
from sim.signalprogram import KIND_SAMPLES

MAX_STEP_S = 2.5e-4
"""Longest RK4 step [s]: a third of the coil's L/R (0.75 ms), as sim.scenario's default."""
MAX_INTERVAL_S = 3600.0
"""Longest advance at once [s] (a rig left idle for an hour is integrated in pieces)."""

_GAUSS = gauss_table()
_NO_LIN = np.zeros((4, 6))


@kernel
def _integrate(x: np.ndarray, dt: float, road_rate: float, voltage: float, coil_live: bool,
               mech: np.ndarray, coil: np.ndarray, ramp: np.ndarray) -> None:
    """x over dt [s] with the voltage held and the road velocity road_rate [m/s]."""
    steps = max(1, math.ceil(dt / MAX_STEP_S))
    h = dt / steps
    ramp[0, 0] = 0.0
    ramp[0, 1] = 0.0
    ramp[1, 0] = dt
    ramp[1, 1] = road_rate * dt
    for s in range(steps):
        t = s * h
        d = derivatives(state_of(x), road_rate, 0.0, voltage, coil_live, PLANT_NONLINEAR,
                        mech, _NO_LIN, coil)
        rk4_step(x, d, t, h, KIND_SAMPLES, ramp[0], ramp, 0.0, voltage, coil_live,
                 PLANT_NONLINEAR, mech, _NO_LIN, coil)


@kernel
def _read(x: np.ndarray, t: float, road_rate: float, voltage: float, coil_live: bool,
          mech: np.ndarray, coil: np.ndarray, sens: np.ndarray, rng: np.ndarray,
          gauss: np.ndarray, out: np.ndarray) -> None:
    """The five measured values [N, m, m, m/s², m/s²] of the state x at time t into out."""
    d = derivatives(state_of(x), road_rate, 0.0, voltage, coil_live, PLANT_NONLINEAR, mech,
                    _NO_LIN, coil)
    w0, w1, w2, w3, w4 = normals5(rng, gauss)
    out[0] = measure_force(coil[KF] * x[4], t, w0, sens)
    out[1] = measure_displacement(x[0], w1, sens)
    out[2] = measure_displacement(x[2], w2, sens)
    out[3] = measure_acceleration(d[1], w3, sens)
    out[4] = measure_acceleration(d[3], w4, sens)


class VirtualRig:
    """The rig at rest on a flat road, driven by coil voltage and road setpoints (module doc).

    State x = [zsusp, żs, zt, żu, i] (sim.plant), deviations from static equilibrium.
    """

    def __init__(self, rig: RigConfig | None = None, *, seed: int = 0) -> None:
        self.rig = rig if rig is not None else RigConfig()
        self.supply_voltage_V = self.rig.actuator.supply_voltage_V
        self.calibration = Calibration.of(self.rig.sensors)
        self._mech = mechanics_vector(self.rig.mechanics)
        self._coil = coil_vector(self.rig.actuator)
        self._sens = sensor_vector(self.rig.sensors)
        self._rng = new_rng(seed)
        self._x = np.zeros(N_STATE)
        self._ramp = np.zeros((2, 2))
        self._values = np.zeros(5)
        self.road_m = 0.0
        self._road_rate = 0.0
        self._voltage = 0.0
        self._enabled = False

    def advance(self, dt_s: float, road_m: float | None) -> None:
        """Integrate dt_s ≥ 0 [s] with the voltage held; the road ramps to road_m [m] (None:
        it stays where it is)."""
        if not (math.isfinite(dt_s) and dt_s >= 0.0):
            raise ValueError(f"dt_s must be >= 0 and finite, got {dt_s!r}")
        target = self.road_m if road_m is None else float(road_m)
        if dt_s == 0.0:
            self._road_rate = 0.0
            self._x[2] += target - self.road_m  # a jump with no time to ramp: zt = zr − zu
            self.road_m = target
            return
        self._road_rate = (target - self.road_m) / dt_s
        left = dt_s
        while left > 0.0:
            piece = min(left, MAX_INTERVAL_S)
            _integrate(self._x, piece, self._road_rate, self._voltage, self._enabled,
                       self._mech, self._coil, self._ramp)
            left -= piece
        self.road_m = target

    def drive(self, voltage_V: float, enabled: bool) -> None:
        """The coil voltage [V] from now on; disabled: driver open, coil current 0 at once."""
        self._voltage = float(voltage_V) if enabled else 0.0
        self._enabled = bool(enabled)
        if not enabled:
            self._x[4] = 0.0

    def measure(self, t_s: float) -> np.ndarray:
        """The measured values [N, m, m, m/s², m/s²] of RIG_CHANNELS now (t_s: mains phase)."""
        _read(self._x, t_s, self._road_rate, self._voltage, self._enabled, self._mech,
              self._coil, self._sens, self._rng, _GAUSS, self._values)
        return self._values.copy()

    def read(self, t_s: float) -> np.ndarray:
        """The ADC counts (int64, RIG_CHANNELS order) of `measure`."""
        return self.calibration.to_counts(self.measure(t_s))

    def truth(self) -> tuple[float, float, float, float, float]:
        """zsusp [m], żs [m/s], zt [m], żu [m/s], i_coil [A] now."""
        x = self._x
        return float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4])
