"""A run on a network rig: `sim.rigloop.MeasuredLoop` fed by a `server.riglink.RigLink`.

`NetworkRun` steps like `sim.simulator.Simulator` (``step()`` once per tick, the same live
changes, e-stop, events), so the loop process drives it with the same code. One tick k:

 1. the newest sample that came since tick k − 1 (the answer to command k − 1) is the
    measurement; none came: the last one is held and the tick is marked stale;
 2. no valid sample for longer than the rig file's link.server_watchdog_ms after a command
    was sent: the run fails ("rig watchdog", a trip event) and the agent is sent an e-stop;
 3. the agent's own flags: its watchdog tripped or a limit cut the actuator → the run fails
    with that reason; an e-stop on the rig's side → the run is e-stopped;
 4. MeasuredLoop computes the duty (same controllers as a simulated run) and the command
    goes out with the road setpoint of the next tick.

After the run, `finish` sends the driver off (an e-stop if the run ended by one) a few times,
for a datagram may be lost, and closes the socket.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from server.riglink import RigLink
from server.rigprotocol import Sample
from sim.params import RigConfig
from sim.rigloop import MeasuredLoop
from sim.scenario import Scenario

FINAL_COMMANDS = 3


def _truth_of(sample: Sample) -> tuple[float, float, float, float, float] | None:
    t = sample.truth
    return None if t is None else (t.zsusp, t.vs, t.zt, t.vu, t.i_coil)


class NetworkRun(MeasuredLoop):
    """A scenario on the rig at the other end of `link` (module docstring)."""

    def __init__(self, scenario: Scenario, rig: RigConfig, link: RigLink) -> None:
        super().__init__(scenario, rig)
        self.link = link
        self.watchdog_s = rig.link.server_watchdog_ms * 1e-3
        first = link.handshake(rig.link.handshake_timeout_s)
        self.hold(first.values)
        self._truth = _truth_of(first.sample)
        self._estop_sent = False
        self.rig_estopped = False

    def step(self) -> np.ndarray:
        """One tick (module docstring); its row, or an empty array when the run is over."""
        if self.done:
            return np.empty(0)
        got = self.link.receive()
        now = time.perf_counter()
        waiting = self.link.waiting_since_s
        if got is None and waiting is not None and now - waiting > self.watchdog_s:
            # measured from the first command left without an answer: a server that was
            # late itself (its ticks show as lateness) does not blame the rig
            self.fail(f"rig watchdog: no sample from the rig for {(now - waiting) * 1e3:.0f} "
                      f"ms after a command (link.server_watchdog_ms = "
                      f"{self.watchdog_s * 1e3:g})")
            self._send_off(estop=True)
            return np.empty(0)
        if got is not None:
            flags = got.sample
            if flags.watchdog_tripped:
                self.fail("the rig's own watchdog tripped: it got no command for "
                          f"{self.link.agent_watchdog_ms} ms and zeroed its duty")
                return np.empty(0)
            if flags.limit_tripped:
                self.fail("the rig reports a limit trip (an end stop or a driver fault cut "
                          "the actuator)")
                return np.empty(0)
            if flags.estopped and not self._estop_sent:  # pressed on the rig's side
                self.estop()
                self.events[-1]["source"] = "rig"
                self.rig_estopped = True
            self._truth = _truth_of(flags)
        # a stale tick holds the last sample's values and its truth
        row = self.step_measured(None if got is None else got.values, self._truth)
        if self.rig_estopped and self.status == "running":
            self.status = "estopped"
        estop = self.estop_pressed
        self._estop_sent = self._estop_sent or estop
        self.link.send(self.duty, self.driver_enabled, estop=estop,
                       road_m=self.road_setpoint(self.tick - 1))
        return row

    def _send_off(self, estop: bool) -> None:
        for _ in range(FINAL_COMMANDS):
            self.link.send(0.0, False, estop=estop)

    def finish(self) -> dict[str, Any]:
        """Driver off (e-stop if the run had one), socket closed; the link's counters."""
        self._send_off(estop=self.estop_pressed or self.status == "failed")
        self.link.close()
        return self.link.summary(self.stale_ticks)
