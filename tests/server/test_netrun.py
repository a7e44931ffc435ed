"""A run on a network rig (server/netrun.py) in this process, against a test socket playing
the agent whose answers come with a delay the test chooses, and may change mid-run (the
virtual agent's --delay-ms is fixed): the start's probe and gate, and the link trips that
end a run, with the e-stop sent to the rig. The whole loop through the real agent and
server is tests/server/test_network_rig.py."""

from __future__ import annotations

import heapq
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from server.netrun import PROBE_COMMANDS, LinkRefusedError, NetworkRun
from server.riglink import RigLink
from sim.calibration import RIG_CHANNELS, Calibration
from sim.params import Link, RigConfig
from sim.presets import preset
from sim.scenario import Scenario, scenario_from_mapping
from wire import qcr2 as rp
from wire.rigsession import Accepted, AgentSessions, Offered

REST = (0, 16384, 16384, 0, 0)  # 0 N, mid-travel, mid-travel, 0 m/s², 0 m/s²
KEY = bytes(range(32))


class ScriptedRig(threading.Thread):
    """Answers every hello request with a hello and every command of the session with a
    sample (qcr2 under KEY), delay_s(n) after it came, n the number of commands so far;
    keeps the commands it got."""

    def __init__(self, delay_s: Callable[[int], float]) -> None:
        super().__init__(daemon=True)
        self.delay_s = delay_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2e-4)
        self.commands: list[rp.Command] = []
        self.sessions = AgentSessions(KEY)
        self._quit = threading.Event()
        self._seq = 0

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def _next(self) -> int:
        self._seq += 1
        return self._seq

    def run(self) -> None:
        due: list[tuple[float, int, bytes, tuple[str, int]]] = []
        while not self._quit.is_set():
            now = time.perf_counter()
            while due and due[0][0] <= now:
                _, _, data, peer = heapq.heappop(due)
                self.sock.sendto(data, peer)
            try:
                data, peer = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            decision = self.sessions.receive(data, time.monotonic_ns())
            if isinstance(decision, Offered):
                at = time.perf_counter() + self.delay_s(len(self.commands))
                hello = rp.Hello(seq=self._next(), timestamp_ns=0, session=decision.session,
                                 nonce=decision.nonce, agent="virtual", channels=RIG_CHANNELS,
                                 adc_bits=16, adc_range_V=10.0)
                heapq.heappush(due, (at, self._seq, self.sessions.seal(hello), peer))
                continue
            assert isinstance(decision, Accepted), decision
            command = decision.command
            self.commands.append(command)
            at = time.perf_counter() + self.delay_s(len(self.commands))
            assert self.sessions.open_id is not None
            sample = rp.Sample(seq=self._next(), timestamp_ns=0, session=self.sessions.open_id,
                               command_seq=command.seq, counts=REST,
                               driver_enabled=command.enable, estopped=command.estop)
            heapq.heappush(due, (at, self._seq, self.sessions.seal(sample), peer))

    def stop(self) -> None:
        self._quit.set()
        self.join(timeout=5.0)
        self.sock.close()


@pytest.fixture
def scripted() -> Iterator[Callable[[Callable[[int], float]], ScriptedRig]]:
    rigs: list[ScriptedRig] = []

    def make(delay_s: Callable[[int], float]) -> ScriptedRig:
        rig = ScriptedRig(delay_s)
        rig.start()
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.stop()


def bump(duration_s: float = 5.0) -> Scenario:
    return scenario_from_mapping({**preset("bump-lqr-actuator"), "duration_s": duration_s})


def network_run(scenario: Scenario, config: RigConfig, port: int) -> NetworkRun:
    link = RigLink("127.0.0.1", port, Calibration.of(config.sensors),
                   round(config.link.agent_watchdog_ms), key=KEY)
    try:
        return NetworkRun(scenario, config, link)
    except BaseException:
        link.close()
        raise


def drive(run: NetworkRun) -> dict[str, Any]:
    """Step about once per period until the run ends; its link summary."""
    try:
        while not run.done:
            if len(run.step()) == 0:
                break
            time.sleep(run.period)
        return run.link_summary()
    finally:
        run.finish()


def test_a_slow_link_is_refused_at_the_start_by_the_gate(scripted: Any) -> None:
    rig = scripted(lambda n: 0.010)  # 10 ms: the actuator 11 periods late, the margin is 6
    with pytest.raises(LinkRefusedError) as refused:
        network_run(bump(), RigConfig(), rig.port)
    reason = str(refused.value)
    assert "the gate refuses this test with the measured link delay" in reason, reason
    assert "gains are stable only up to 6 (round trips under 6 ms at 1000 Hz)" in reason
    assert "closed loop unstable at 1000 Hz" in reason
    # nothing was driven: the handshake's and the probe's commands leave the driver off
    assert len(rig.commands) >= PROBE_COMMANDS
    assert not any(c.enable for c in rig.commands)


def test_a_round_trip_beyond_the_rig_files_limit_is_refused(scripted: Any) -> None:
    rig = scripted(lambda n: 0.004)  # stable for the gains (4-5 periods), above 3 ms
    config = RigConfig(link=Link(max_rtt_ms=3.0))
    with pytest.raises(LinkRefusedError, match=r"beyond link\.max_rtt_ms = 3$"):
        network_run(bump(), config, rig.port)


def test_a_delay_that_grows_beyond_the_gains_margin_trips_the_run(scripted: Any) -> None:
    """0 ms, then 8 ms from the 300th command: the windowed median reaches the gains' delay
    margin (6 ms): a link_delay trip, the run failed, the rig sent e-stops."""
    rig = scripted(lambda n: 0.0 if n < 300 else 0.008)
    config = RigConfig(link=Link(window_s=0.2))
    run = network_run(bump(), config, rig.port)
    assert run.delay_margin_ticks == 6 and run.health.delay_limit_s == pytest.approx(6e-3)
    summary = drive(run)
    assert run.status == "failed", run.status
    assert run.failure is not None and run.failure.startswith("link round trip "), run.failure
    assert "where the test's gains lose stability" in run.failure
    (trip,) = [e for e in run.events if e["kind"] == "trip"]
    assert trip["limit"] == "link_delay" and trip["value"] >= 6e-3 and trip["reason"] == \
        run.failure
    assert run.tick < run.ticks  # long before the test's end
    assert summary["trip"] == run.failure and summary["delay_ticks"] >= 7
    time.sleep(0.05)
    last = rig.commands[-1]
    assert last.estop and not last.enable  # the rig is told: driver off


def test_a_delay_beyond_the_rig_files_limit_trips_the_run(scripted: Any) -> None:
    """A passive test (no delay margin): 0 ms, then 12 ms beyond link.max_rtt_ms = 10."""
    passive = scenario_from_mapping({**preset("bump-passive"), "actuator": {"kind": "voice_coil"},
                                     "duration_s": 5.0})
    rig = scripted(lambda n: 0.0 if n < 300 else 0.012)
    config = RigConfig(link=Link(window_s=0.2, max_rtt_ms=10.0))
    run = network_run(passive, config, rig.port)
    assert run.health.delay_limit_s is None  # no gains: only the rig file's limit
    drive(run)
    assert run.status == "failed"
    assert run.failure is not None and run.failure.endswith(
        "(median over the last 0.2 s) exceeds link.max_rtt_ms = 10"), run.failure


def test_a_good_link_runs_to_the_end(scripted: Any) -> None:
    rig = scripted(lambda n: 0.0)
    run = network_run(bump(0.5), RigConfig(), rig.port)
    summary = drive(run)
    assert run.status == "finished" and summary["trip"] is None
    assert summary["delay_ticks"] == 1 and summary["window_loss"] == 0.0
    assert summary["max_rtt_ms"] == 20.0 and summary["max_loss_fraction"] == 0.2
    assert summary["delay_limit_ms"] == pytest.approx(6.0)


def soft_bump() -> Scenario:
    """LQR through a soft force loop: stable to far beyond 30 periods of delay."""
    mapping = preset("bump-lqr-actuator")
    mapping["actuator"]["force_pid"] = {"kp": 0.1, "ki": 5.0, "kd": 0.0}
    return scenario_from_mapping({**mapping, "duration_s": 1.0})


def test_the_margin_search_stops_at_30_periods(scripted: Any) -> None:
    """link.max_rtt_ms = 100 would allow 101 periods; the gate looks up to 30 (stable there),
    so 30 periods is the run's delay limit, and a 35 ms link is refused at the start."""
    config = RigConfig(link=Link(max_rtt_ms=100.0, window_s=0.5))
    good = network_run(soft_bump(), config, scripted(lambda n: 0.0).port)
    try:
        assert good.delay_margin_ticks == 30
        assert good.health.delay_limit_s == pytest.approx(0.030)
    finally:
        good.finish()
    with pytest.raises(LinkRefusedError, match="it checks gains only up to 30 periods"):
        network_run(soft_bump(), config, scripted(lambda n: 0.035).port)
