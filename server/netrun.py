"""A run on a network rig: `sim.rigloop.MeasuredLoop` fed by a `server.riglink.RigLink`.

`NetworkRun` steps like `sim.simulator.Simulator` (``step()`` once per tick, the same live
changes, e-stop, events), so the loop process drives it with the same code.

At the start, after the handshake, the link is probed: PROBE_COMMANDS commands with the
driver disabled, one per control period (at most 1 ms apart), and the median of their round
trips is the link's delay (then a second handshake: the held sample is fresh, every command
has its answer).
The gate (sim.gate) judges the test's gains with the actuation delay that round trip makes,
d = ⌊rtt/T⌋ + 1 periods (sim.gate.delay_ticks_of), and computes the gains' delay margin:
the largest d (up to the one link.max_rtt_ms makes) at which they are stable. A delay beyond
the margin, or a round trip beyond link.max_rtt_ms, refuses the run (`LinkRefusedError`,
with the reason): the test never starts. Live gain changes compute the margin again (one
small eigenvalue problem per period of delay, a few ms between two ticks).

One tick k:

 1. the newest sample that came since tick k − 1 (the answer to command k − 1) is the
    measurement; none came: the last one is held and the tick is marked stale;
 2. the watchdog's verdict (server.linkwatchdog, a pure state machine on this tick's time):
    no valid sample for longer than the rig file's link.server_watchdog_ms after a command
    was sent: the run fails ("rig watchdog", a trip event) and the agent is sent an e-stop;
    the agent's own flags: its watchdog tripped or a limit cut the actuator → the run fails
    with that reason; an e-stop on the rig's side → this tick is computed with the actuator
    at zero and the run is e-stopped;
 4. every CHECK_TICKS ticks, the link's health over its window (server.linkhealth): a median
    round trip beyond link.max_rtt_ms or at the gains' delay margin, or a loss beyond
    link.max_loss_fraction, fails the run like the watchdog (a trip event with limit
    "link_delay" or "link_loss", the agent sent an e-stop);
 5. MeasuredLoop computes the duty (same controllers as a simulated run) and the command
    goes out with the road setpoint of the next tick.

After the run, `finish` sends the driver off (an e-stop if the run ended by one) a few times,
for a datagram may be lost, and closes the socket.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from server.linkhealth import LinkHealth, LinkTrip
from server.linkwatchdog import LinkVerdict, LinkWatchdog, SampleFlags
from server.riglink import RigLink, RigLinkError
from sim.gate import check_gains, delay_margin, delay_ticks_of
from sim.params import RigConfig
from sim.pid import PidGains
from sim.rigloop import MeasuredLoop
from sim.scenario import Scenario
from wire.qcr2 import Sample

FINAL_COMMANDS = 3
PROBE_COMMANDS = 50
"""Driver-disabled commands sent at the start to measure the round trip."""
PROBE_PACE_S = 1e-3
"""The probe sends a command every control period, at most this long apart."""
CHECK_TICKS = 10
"""The link's health is judged every this many ticks (a verdict takes ~0.1 ms)."""
MARGIN_SEARCH_TICKS = 30
"""The delay margin is looked for up to this many periods at most: a search costs one
eigenvalue problem per period (about 10 ms for 30, between two ticks on a live change)."""
REASON_TICKS = 100
"""Beyond this delay [periods] a refusal does not ask the gate which gain is to blame (its
search grows with the cube of the delay)."""


class LinkRefusedError(RuntimeError):
    """The link is too slow for this test (the gate, or link.max_rtt_ms): it does not start."""


def _truth_of(sample: Sample) -> tuple[float, float, float, float, float] | None:
    t = sample.truth
    return None if t is None else (t.zsusp, t.vs, t.zt, t.vu, t.i_coil)


def _flags_of(sample: Sample) -> SampleFlags:
    return SampleFlags(watchdog_tripped=sample.watchdog_tripped,
                       limit_tripped=sample.limit_tripped, estopped=sample.estopped)


class NetworkRun(MeasuredLoop):
    """A scenario on the rig at the other end of `link` (module docstring). Raises
    RigLinkError when the rig does not answer, LinkRefusedError when the link is too slow."""

    def __init__(self, scenario: Scenario, rig: RigConfig, link: RigLink) -> None:
        super().__init__(scenario, rig)
        self.link = link
        self.watchdog_s = rig.link.server_watchdog_ms * 1e-3
        first = link.handshake(rig.link.handshake_timeout_s)
        self.hold(first.values)
        self._truth = _truth_of(first.sample)
        self.rig_estopped = False
        max_rtt_s = rig.link.max_rtt_ms * 1e-3
        self.health = LinkHealth(window_s=rig.link.window_s, grace_s=max_rtt_s,
                                 max_loss_fraction=rig.link.max_loss_fraction,
                                 max_rtt_s=max_rtt_s)
        self.link_trip: str | None = None
        rig_files = delay_ticks_of(max_rtt_s, self.period)
        self.delay_cap_ticks = min(MARGIN_SEARCH_TICKS, rig_files)
        """The margin is looked for up to the delay link.max_rtt_ms makes (beyond, it trips)
        or MARGIN_SEARCH_TICKS, whichever is less."""
        self._searched_to_the_limit = rig_files <= MARGIN_SEARCH_TICKS
        self._gains: dict[str, Any] = {}  # live changes, as sim.gate's keyword arguments
        self.start_rtt_s, probed = self._probe(rig.link.handshake_timeout_s)
        self.delay_margin_ticks = self._judge_start(probed)
        # a sample after every command again (the watchdog starts afresh), and a fresh one
        fresh = link.handshake(rig.link.handshake_timeout_s)
        self.hold(fresh.values)
        self._truth = _truth_of(fresh.sample)
        link.answers.clear()
        self.watchdog = LinkWatchdog(self.watchdog_s)
        """The server's watchdog (server.linkwatchdog), from the first tick on."""

    # -- the start: probe, gate ---------------------------------------------------------

    def _probe(self, timeout_s: float) -> tuple[float, int]:
        """Send PROBE_COMMANDS driver-disabled commands a period (at most PROBE_PACE_S) apart
        and wait for their answers (all, or none more for 2·link.max_rtt_ms, or timeout_s
        after the last); (median round trip [s], answers)."""
        link = self.link
        probe: set[int] = set()
        link.answers.clear()
        rtts: list[float] = []
        quiet_s = 2.0 * self.health.max_rtt_s
        last_send = last_answer = 0.0

        def take() -> None:
            nonlocal last_answer
            link.receive()
            for seq, rtt in link.answers:
                if seq in probe:
                    probe.discard(seq)
                    rtts.append(rtt)
                    last_answer = time.perf_counter()
            link.answers.clear()

        for _ in range(PROBE_COMMANDS):
            probe.add(link.send(0.0, False))
            last_send = time.perf_counter()
            take()
            time.sleep(min(self.period, PROBE_PACE_S))
        deadline = last_send + timeout_s
        while probe and (now := time.perf_counter()) < deadline:
            if rtts and now - max(last_answer, last_send) > quiet_s:
                break
            take()
            time.sleep(PROBE_PACE_S)
        if not rtts:
            host, port = link.address
            raise RigLinkError(f"the rig at udp://{host}:{port} answered the hello but none "
                               f"of {PROBE_COMMANDS} probe commands within {timeout_s:g} s "
                               "(link.handshake_timeout_s)")
        return statistics.median(rtts), len(rtts)

    def _margin(self) -> int | None:
        """The gains' delay margin [periods] (sim.gate.delay_margin), up to the cap; None
        without feedback gains (no delay makes the loop unstable)."""
        return delay_margin(self.scenario, self.rig, max_ticks=self.delay_cap_ticks,
                            **self._gains)

    def _judge_start(self, answers: int) -> int | None:
        """LinkRefusedError if the measured delay is beyond the gains' margin or the round trip
        beyond link.max_rtt_ms; the margin otherwise (and the health's delay limit)."""
        rtt, period = self.start_rtt_s, self.period
        ticks = delay_ticks_of(rtt, period)
        margin = self._margin()
        measured = (f"the link's round trip is {rtt * 1e3:.3g} ms (median of {answers} probe "
                    f"commands)")
        if margin is not None and ticks > margin and margin < self.delay_cap_ticks:
            why = ""
            if ticks <= REASON_TICKS:
                why = ": " + check_gains(self.scenario, self.rig, delay_ticks=ticks,
                                         **self._gains).reason
            raise LinkRefusedError(
                f"the gate refuses this test with the measured link delay: {measured}, so "
                f"the actuator acts {ticks} periods late, and its gains are stable only up to "
                f"{margin} ({self._limit_text(margin)}){why}")
        if margin is not None and ticks > margin and not self._searched_to_the_limit:
            raise LinkRefusedError(
                f"the gate refuses this test with the measured link delay: {measured}, so "
                f"the actuator acts {ticks} periods late, and it checks gains only up to "
                f"{MARGIN_SEARCH_TICKS} periods ({self._limit_text(margin)})")
        if rtt > self.health.max_rtt_s:
            raise LinkRefusedError(f"{measured}, beyond link.max_rtt_ms = "
                                   f"{self.health.max_rtt_s * 1e3:g}")
        self._set_delay_limit(margin)
        return margin

    def _limit_text(self, margin: int) -> str:
        return f"round trips under {margin * self.period * 1e3:.3g} ms at {self.rate_hz:g} Hz"

    @property
    def rate_hz(self) -> float:
        return self.scenario.control_rate_hz

    def _set_delay_limit(self, margin: int | None) -> None:
        """The health's delay limit: none without feedback gains, or when the gains are
        stable up to the delay the rig file's link.max_rtt_ms makes (that limit comes
        first)."""
        if margin is None or (margin >= self.delay_cap_ticks and self._searched_to_the_limit):
            self.health.set_delay_limit(None)
        else:
            self.health.set_delay_limit(
                margin * self.period,
                f"the gate (sim.gate) finds them stable with the actuator up to {margin} "
                f"periods late ({self._limit_text(margin)})")

    # -- live gains: the margin again -----------------------------------------------------

    def _regate(self, name: str, value: Any) -> None:
        self._gains[name] = value
        self.delay_margin_ticks = self._margin()
        self._set_delay_limit(self.delay_margin_ticks)

    def set_force_pid(self, gains: PidGains) -> int:
        index = super().set_force_pid(gains)
        self._regate("force_pid", gains)
        return index

    def set_position_pid(self, gains: PidGains) -> int:
        index = super().set_position_pid(gains)
        self._regate("position_pid", gains)
        return index

    def set_lqr_gain(self, K: np.ndarray) -> int:
        index = super().set_lqr_gain(K)
        self._regate("lqr_K", self.gain)
        return index

    def set_skyhook(self, c_sky_Nspm: float) -> int:
        index = super().set_skyhook(c_sky_Nspm)
        self._regate("skyhook_c_sky_Nspm", c_sky_Nspm)
        return index

    def step(self) -> np.ndarray:
        """One tick (module docstring); its row, or an empty array when the run is over."""
        if self.done:
            return np.empty(0)
        got = self.link.receive()
        now = time.perf_counter()
        for seq, rtt in self.link.answers:
            self.health.answered(seq, rtt)
        self.link.answers.clear()
        verdict = self.watchdog.tick(now, None if got is None else _flags_of(got.sample))
        if verdict is LinkVerdict.SILENT:
            silent_ms = self.watchdog.silent_for_s(now) * 1e3
            self.fail(f"rig watchdog: no sample from the rig for {silent_ms:.0f} ms after a "
                      f"command (link.server_watchdog_ms = {self.watchdog_s * 1e3:g})")
            self._send_off(estop=True)
            return np.empty(0)
        if verdict is LinkVerdict.AGENT_WATCHDOG:
            self.fail("the rig's own watchdog tripped: it got no command for "
                      f"{self.link.agent_watchdog_ms} ms and zeroed its duty")
            return np.empty(0)
        if verdict is LinkVerdict.RIG_LIMIT:
            self.fail("the rig reports a limit trip (an end stop or a driver fault cut the "
                      "actuator)")
            return np.empty(0)
        if verdict is LinkVerdict.RIG_ESTOP:  # pressed on the rig's side
            self.estop()
            self.events[-1]["source"] = "rig"
            self.rig_estopped = True
        if got is not None:
            self._truth = _truth_of(got.sample)
        if self.tick % CHECK_TICKS == 0 and (trip := self.health.verdict(now)) is not None:
            self._trip_link(trip)
            return np.empty(0)
        # a stale tick holds the last sample's values and its truth
        row = self.step_measured(None if got is None else got.values, self._truth)
        if self.rig_estopped and self.status == "running":
            self.status = "estopped"
        estop = self.estop_pressed
        seq = self.link.send(self.duty, self.driver_enabled, estop=estop,
                             road_m=self.road_setpoint(self.tick - 1))
        self.watchdog.sent(time.perf_counter(), estop)
        self.health.sent(seq, now)
        return row

    def _trip_link(self, trip: LinkTrip) -> None:
        """Fail the run on the link's health, like the watchdog: trip event, e-stop sent."""
        f = trip.figures
        value = f.delay_s if trip.limit == "link_delay" else f.loss_fraction
        self.link_trip = trip.reason
        self.fail(trip.reason, trip.limit, **({} if value is None else {"value": value}))
        self._send_off(estop=True)

    def link_summary(self) -> dict[str, Any]:
        """The link's counters over the run (RigLink.summary) and, now, its windowed figures,
        the measured delay and the limits (GET /api/stats "link", the run's link event)."""
        f = self.health.figures(time.perf_counter())
        delay = f.delay_s if f.delay_s is not None else self.start_rtt_s
        ms = 1e3
        limit = self.health.delay_limit_s

        def in_ms(x: float | None) -> float | None:
            return None if x is None else x * ms

        return {
            **self.link.summary(self.stale_ticks),
            "window_s": f.window_s, "window_commands": f.commands,
            "window_lost": f.lost, "window_loss": f.loss_fraction,
            "window_rtt_p50_ms": in_ms(f.rtt_p50_s), "window_rtt_p99_ms": in_ms(f.rtt_p99_s),
            "window_rtt_max_ms": in_ms(f.rtt_max_s),
            "start_rtt_ms": self.start_rtt_s * ms,
            "delay_ticks": delay_ticks_of(delay, self.period),
            "delay_margin_ticks": self.delay_margin_ticks,
            "delay_limit_ms": in_ms(limit),
            "max_rtt_ms": self.health.max_rtt_s * ms,
            "max_loss_fraction": self.health.max_loss_fraction,
            "trip": self.link_trip,
        }

    def _send_off(self, estop: bool) -> None:
        for _ in range(FINAL_COMMANDS):
            self.link.send(0.0, False, estop=estop)

    def finish(self) -> dict[str, Any]:
        """Driver off (e-stop if the run had one), socket closed; the link's counters."""
        self._send_off(estop=self.estop_pressed or self.status == "failed")
        self.link.close()
        return self.link.summary(self.stale_ticks)
