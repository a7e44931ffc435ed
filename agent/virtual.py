"""The virtual backend: sim.virtualrig.VirtualRig behind the agent, in real time.

The rig is integrated over whatever time passed on the agent's clock between two calls, with
the coil voltage of the last actuate held (zero-order hold, as the MD10C holds its duty):

    actuate(now, duty, enabled, road)   advance(now − last, road), then the coil voltage
                                        v = duty·V_supply (driver open when not enabled)
    read(now)                           advance(now − last, None), then the counts of
                                        RIG_CHANNELS at t = now − first call (mains phase)

The first call only starts the clock. With the driver open for longer than SETTLED_S the
passive rig has settled (its slowest mode decays in ~0.4 s), so a longer gap, an idle hour,
is integrated as SETTLED_S: the first command after it is answered in milliseconds.

End stop: the virtual rig has a limit switch at the rig file's [limits]
suspension_travel_limit_m: while the true |zsusp| is beyond it, readings say limit_tripped
(the agent then cuts the driver, docs/agents.md).
"""

from __future__ import annotations

from agent.backend import Reading
from sim.calibration import RIG_CHANNELS
from sim.params import RigConfig
from sim.virtualrig import VirtualRig
from wire.qcr2 import Truth

SETTLED_S = 10.0
"""Longest gap [s] integrated with the driver open; longer ones are integrated as this."""


class VirtualBackend:
    """A simulated rig answering like hardware (module doc); kind "virtual".

    seed: the sensor noise generator's seed, in [0, 2^63). truth: readings carry the true
    state (the protocol's truth block), for comparing an estimator with it.
    """

    kind = "virtual"

    def __init__(self, rig: RigConfig, *, seed: int, truth: bool) -> None:
        self._rig = VirtualRig(rig, seed=seed)
        _warm_up(rig)
        self.channels: tuple[str, ...] = RIG_CHANNELS
        self.adc_bits = int(rig.sensors.adc_bits)
        self.adc_range_V = float(rig.sensors.adc_range_V)
        self._travel_limit_m = rig.limits.suspension_travel_limit_m
        self._truth = truth
        self._start_s: float | None = None
        self._last_s = 0.0
        self._enabled = False

    def _advance_to(self, now_s: float, road_m: float | None) -> float:
        """Integrate up to now_s [s]; the time [s] since the first call."""
        if self._start_s is None:
            self._start_s = self._last_s = now_s
        dt = max(now_s - self._last_s, 0.0)
        if not self._enabled:
            dt = min(dt, SETTLED_S)
        if dt > 0.0 or road_m is not None:
            self._rig.advance(dt, road_m)
        self._last_s = max(now_s, self._last_s)
        return now_s - self._start_s

    def actuate(self, now_s: float, duty: float, enabled: bool, road_m: float | None) -> None:
        """From now_s [s] on: coil voltage duty·V_supply with the driver enabled, or 0 V with
        it open; road_m: the road setpoint [m] reached now, ramped from the last (None:
        the road stays)."""
        self._advance_to(now_s, road_m)
        self._rig.drive(duty * self._rig.supply_voltage_V, enabled)
        self._enabled = enabled

    def read(self, now_s: float) -> Reading:
        """The five channels' counts at now_s [s], the end stop, the truth if asked for."""
        counts = self._rig.read(self._advance_to(now_s, None))
        state = self._rig.truth()
        return Reading(
            counts=tuple(int(c) for c in counts),
            limit_tripped=abs(state[0]) >= self._travel_limit_m,
            truth=Truth(*state) if self._truth else None,
        )

    def close(self) -> None:
        """Driver open, duty 0 (nothing else to release)."""
        self._rig.drive(0.0, False)
        self._enabled = False


def _warm_up(rig: RigConfig) -> None:
    """Load (or compile) the rig's machine code now, on a throwaway rig: the first command
    is then answered in microseconds, not after numba's 0.2 s (or 20 s) start."""
    scratch = VirtualRig(rig, seed=0)
    scratch.advance(1e-3, None)
    scratch.read(0.0)
