"""`quartercar agent --virtual` on loopback, driven by a test socket acting as the server.

Real agent subprocesses (and one in-process agent stopped by its stop_event): the hello and
the samples, the physics' sign, the watchdog's 0.1 s and its cap, garbage and old commands,
e-stop, the end-stop limit, the fault injection (drop, delay, stall), SIGTERM, the key file
and the CLI's errors. The agents use a key file of a temporary folder (KEY_FILE).
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import queue
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_agent import Client, make_key_file
from live_server import child_environment

from agent.cli import add_agent_parser
from agent.faults import Faults
from agent.loop import LOG_STATES, Counters, run_agent
from agent.virtual import VirtualBackend
from server.cli import main
from sim.calibration import FORCE, RIG_CHANNELS, ZSUSP, ZT, Calibration
from sim.params import RigConfig
from wire import rigkey
from wire.qcr2 import Hello, Sample, encode

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "agents.md"
LISTEN_TIMEOUT_S = 120.0  # the first start after an edit of sim/ compiles the rig (numba)
CALIBRATION = Calibration.of(RigConfig().sensors)
Line = tuple[float, dict[str, Any]]  # arrival time on this test's clock, the JSON object
Message = Hello | Sample
KEY_FILE = make_key_file()
KEY = rigkey.read(KEY_FILE)
NS_PER_MS = 1_000_000
DELAY_NS = 20 * NS_PER_MS
"""--delay-ms 20 of the delay test [ns]."""
CLOCK_SLACK_NS = 1_000
"""time.monotonic()'s float seconds against monotonic_ns() [ns]: a lower bound's margin."""
LOG_T_SLACK_S = 2e-6
"""The log's "t" is rounded to the µs: two of them differ by up to 1 µs more or less."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Agent:
    """`python -m server.cli agent --virtual OPTIONS` on a free loopback port; its JSON log
    lines as they arrive, stamped with time.monotonic()."""

    def __init__(self, *options: str) -> None:
        self.port = free_udp_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "agent", "--virtual", "--port", str(self.port),
             "--key", str(KEY_FILE), *options], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, env=child_environment())
        self._lines: queue.Queue[Line | None] = queue.Queue()
        self.seen: list[Line] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for text in self.proc.stdout:
            arrival = time.monotonic()
            try:
                line = json.loads(text)
            except json.JSONDecodeError:
                line = {"state": "<not JSON>", "text": text}
            self._lines.put((arrival, line))
        self._lines.put(None)

    def wait_for(self, state: str, timeout_s: float = 5.0) -> Line:
        """The next log line of that state (the lines before it go to self.seen too)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                item = self._lines.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                raise AssertionError(f"no {state!r} line within {timeout_s} s, saw "
                                     f"{[line['state'] for _, line in self.seen]}") from None
            if item is None:
                self.proc.wait(timeout=10)
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise AssertionError(f"the agent exited ({self.proc.returncode}): {err}")
            self.seen.append(item)
            assert item[1]["state"] != "<not JSON>", item
            assert isinstance(item[1]["t"], float)
            if item[1]["state"] == state:
                return item

    def start(self) -> Agent:
        self.wait_for("listening", LISTEN_TIMEOUT_S)
        return self

    def terminate(self) -> tuple[int, dict[str, Any]]:
        """SIGTERM; the exit code and the `stopped` line."""
        self.proc.send_signal(signal.SIGTERM)
        _, stopped = self.wait_for("stopped", 10.0)
        return self.proc.wait(timeout=10), stopped

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._reader.join(timeout=10)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()


def request_until_hello(client: Client, attempts: int = 60) -> int:
    """Hello requests until a hello came (an agent with --drop loses some); how many."""
    for attempt in range(1, attempts + 1):
        client.request()
        try:
            if isinstance(client.recv(0.2), Hello):
                return attempt
        except TimeoutError:
            continue
    raise AssertionError(f"no hello after {attempts} requests")


def paced(period_s: float, duration_s: float) -> Iterator[int]:
    """0, 1, 2, … at start + k·period_s, for duration_s."""
    start = time.monotonic()
    for k in range(round(duration_s / period_s)):
        time.sleep(max(start + k * period_s - time.monotonic(), 0.0))
        yield k


def samples(received: list[tuple[float, Message]]) -> list[tuple[float, Sample]]:
    return [(t, m) for t, m in received if isinstance(m, Sample)]


@pytest.fixture(scope="module")
def agent() -> Iterator[Agent]:
    a = Agent()
    try:
        yield a.start()
    finally:
        a.close()


@pytest.fixture
def client(agent: Agent) -> Iterator[Client]:
    c = Client(agent.port, KEY)
    yield c
    c.close()


# --- protocol and physics ---------------------------------------------------------------


def test_the_agent_says_hello_then_answers_with_counts_at_rest(agent: Agent,
                                                               client: Client) -> None:
    _, listening = agent.seen[0]
    assert listening["state"] == "listening"
    assert (listening["host"], listening["port"]) == ("127.0.0.1", agent.port)
    assert (listening["agent"], listening["channels"]) == ("virtual", list(RIG_CHANNELS))

    client.request()
    hello = client.recv()
    assert isinstance(hello, Hello) and hello.session == client.session.id
    assert (hello.agent, hello.channels, hello.adc_bits, hello.adc_range_V) == (
        "virtual", RIG_CHANNELS, 16, 10.0)
    cmd = client.send()  # the session's first command opens it
    sample = client.sample()
    assert sample.command_seq == cmd.seq and sample.session == hello.session
    _, opened = agent.wait_for("session")
    assert opened["session"] == f"{hello.session:016x}" and opened["command_seq"] == cmd.seq
    assert not (sample.driver_enabled or sample.watchdog_tripped or sample.estopped)
    si = CALIBRATION.to_si(np.array(sample.counts))
    assert abs(si[ZSUSP]) < 1e-3 and abs(si[ZT]) < 1e-3  # m
    assert abs(si[FORCE]) < 5.0  # N: 0.2 N noise, 1.5 N mains pick-up
    assert sample.truth is not None and sample.truth.i_coil == 0.0

    again = client.send()  # the same session: no second hello
    assert client.sample().command_seq == again.seq


def test_a_positive_duty_pushes_the_masses_apart(agent: Agent, client: Client) -> None:
    client.hello()
    received = []
    for _ in paced(0.001, 0.3):
        client.send(0.5, enable=True, watchdog_ms=500)  # capped at the agent's 100 ms
        received += client.collect()
    client.send()  # driver off again
    received += client.collect(quiet_s=0.1)
    got = [s for _, s in samples(received)]
    assert len(got) >= 0.9 * 300
    assert all(s.driver_enabled for s in got[:-1]) and not got[-1].driver_enabled
    assert [s.command_seq for s in got] == sorted(s.command_seq for s in got)
    last = got[-20:-1]
    # Fa = Kf·i > 0 extends the suspension: zsusp = zu − zs falls (docs/physics.md §1)
    assert all(s.truth is not None and s.truth.zsusp < -3e-3 for s in last)
    assert all(s.truth is not None and s.truth.i_coil > 1.0 for s in last)
    si = CALIBRATION.to_si(np.array([s.counts for s in last]))
    assert np.mean(si[:, ZSUSP]) < -3e-3  # m, as the transducer reports it
    assert np.mean(si[:, FORCE]) > 10.0  # N: Kf·i ≈ 10 N/A · 1.7 A
    agent.wait_for("commanding")
    agent.wait_for("idle")


def test_the_watchdog_cuts_the_driver_after_the_commands_50_ms(
        agent: Agent, client: Client) -> None:
    client.hello()
    for _ in paced(0.001, 0.05):
        last = client.send(0.2, enable=True)
        client.collect()
    # how soon after the 50 ms is the agent's scheduling: a benchmark figure
    # (bench/rig_benchmark.py); never before is agent.safety's (its fake-clock tests); here,
    # the wiring, within a bound no hiccup breaks
    arrival, trip = agent.wait_for("watchdog_trip", 5.0)
    assert arrival - client.sent_at[last.seq] < 5.0  # s, on this test's clock
    assert (trip["duty"], trip["watchdog_ms"]) == (0, 50)
    assert 50.0 <= trip["since_ms"] < 5000.0
    client.collect(quiet_s=0.05)

    after = client.send()  # the answer to the first command after the trip reports it once
    first = client.sample()
    assert (first.command_seq, first.watchdog_tripped, first.driver_enabled) == (
        after.seq, True, False)
    assert first.truth is not None and first.truth.i_coil == 0.0
    client.send()
    assert not client.sample().watchdog_tripped


def test_the_agent_caps_the_watchdog_a_command_asks_for(agent: Agent, client: Client) -> None:
    """A command may ask for up to 1000 ms; the agent applies its --max-watchdog-ms (100)."""
    _, listening = agent.seen[0]
    assert listening["max_watchdog_ms"] == 100
    client.hello()
    client.send(0.2, enable=True, watchdog_ms=1000)
    assert client.sample().driver_enabled
    _, trip = agent.wait_for("watchdog_trip", 5.0)
    assert (trip["duty"], trip["watchdog_ms"]) == (0, 100)
    assert 100.0 <= trip["since_ms"] < 1000.0  # the command's 1000 ms was not used
    after = client.send()
    assert client.sample().watchdog_tripped and after.seq == client.seq


def test_garbage_and_old_commands_are_counted_and_ignored(agent: Agent, client: Client) -> None:
    client.hello()
    on = client.send(enable=True, watchdog_ms=1000)
    _, before = agent.wait_for("commanding")
    good = client.session.seal(on)
    session = client.session.id
    assert session is not None
    garbage = [
        np.random.default_rng(1).bytes(52),
        good[:20],  # truncated command
        good + b"\x00",  # one byte too many
        b"XCR2" + good[4:],  # bad magic
        b"QCR1\x01" + good[5:],  # the first protocol version
        good[:6] + struct.pack("<H", 0x8001) + good[8:],  # unknown flag bit
        encode(Sample(seq=1, timestamp_ns=0, session=session, command_seq=0, counts=(1, 2, 3)),
               KEY),  # not a message an agent takes
        encode(Hello(seq=0, timestamp_ns=0, session=session, nonce=bytes(16), agent="virtual",
                     channels=("a",), adc_bits=16, adc_range_V=10.0), KEY),
    ]
    for data in garbage:
        client.send_raw(data)
    forged = dataclasses.replace(client.command(1.0, enable=True), seq=on.seq + 100)
    client.send_raw(encode(forged, bytes(32)))  # the open session's id, another key
    client.send_raw(encode(dataclasses.replace(forged, session=session ^ 1), bytes(32)))
    client.send_raw(good[:-1] + bytes([good[-1] ^ 1]))  # its tag altered
    client.send_raw(good)  # a duplicate
    client.send_raw(client.session.seal(client.command(seq=(on.seq - 5) % 2**32)))  # late
    off = client.send()
    _, after = agent.wait_for("idle")
    answered = [s.command_seq for _, s in samples(client.collect(quiet_s=0.1))]
    assert answered == [on.seq, off.seq]
    delta = {k: after["counters"][k] - before["counters"][k] for k in before["counters"]}
    assert (delta["garbage"], delta["unauthenticated"], delta["wrong_session"], delta["old"],
            delta["commands"]) == (len(garbage), 2, 1, 2, 1)

    # a session opened near the wrap: seq wraps at 2^32
    wrapping = Client(agent.port, KEY)
    try:
        wrapping.seq = 2**32 - 3
        assert wrapping.hello().command_seq == 2**32 - 1
        wrapping.send(seq=2**32 - 2)  # older: ignored
        wrapping.send(seq=0)  # newer than 2^32 − 1
        assert [s.command_seq for _, s in samples(wrapping.collect(quiet_s=0.1))] == [0]
    finally:
        wrapping.close()


def test_an_estop_disables_the_driver_until_a_command_without_it(agent: Agent,
                                                                 client: Client) -> None:
    client.hello()
    client.send(0.3, enable=True)
    assert client.sample().driver_enabled
    agent.wait_for("commanding")
    for _ in range(2):
        client.send(0.3, enable=True, estop=True)
        stopped = client.sample()
        assert (stopped.estopped, stopped.driver_enabled) == (True, False)
        assert stopped.truth is not None and stopped.truth.i_coil == 0.0
    _, line = agent.wait_for("estop")
    assert line["peer"] == f"127.0.0.1:{client.sock.getsockname()[1]}"
    client.send(0.3, enable=True)
    resumed = client.sample()
    assert (resumed.estopped, resumed.driver_enabled) == (False, True)
    agent.wait_for("commanding")
    client.send()
    client.sample()
    agent.wait_for("idle")


def test_the_virtual_end_stop_latches_until_an_enable_clear_command(tmp_path: Path) -> None:
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text("[limits]\nsuspension_travel_limit_m = 0.004\n")
    agent = Agent("--rig-file", str(rig_file))
    client = Client(agent.port, KEY)
    try:
        agent.start()
        client.hello()
        tripped: Sample | None = None
        for _ in paced(0.001, 1.0):
            client.send(1.0, enable=True, watchdog_ms=500)
            got = [s for _, s in samples(client.collect())]
            tripped = next((s for s in got if s.limit_tripped), None)
            if tripped is not None:
                break
        assert tripped is not None and not tripped.driver_enabled
        assert tripped.truth is not None and tripped.truth.zsusp <= -0.004
        _, line = agent.wait_for("limit_trip")
        assert line["duty"] == 0 and line["driver_was_enabled"]
        client.send(1.0, enable=True)  # still latched: the driver stays off
        held = [s for _, s in samples(client.collect(quiet_s=0.05))][-1]
        assert (held.limit_tripped, held.driver_enabled) == (True, False)
        for _ in paced(0.001, 1.0):  # the rig settles back inside the limit
            client.send()
        agent.wait_for("idle")
        client.collect(quiet_s=0.05)
        client.send(0.0, enable=True)
        assert client.sample().driver_enabled
        agent.wait_for("commanding")
    finally:
        client.close()
        agent.close()


# --- fault injection, stop --------------------------------------------------------------


def test_drop_loses_datagrams_each_way_reproducibly_and_sigterm_reports_counters() -> None:
    agents = [Agent("--drop", "0.5", "--seed", "7") for _ in range(2)]  # started together
    clients: list[Client] = []
    try:
        for a in agents:
            a.start()
            clients.append(Client(a.port, KEY))
        n = 400
        requests = [request_until_hello(c) for c in clients]  # the same for the same seed
        assert requests[0] == requests[1]
        received: list[list[tuple[float, Message]]] = [[], []]
        for _ in paced(0.001, n / 1000):
            for c, got in zip(clients, received, strict=True):
                c.send()
                got += c.collect()
        answered = []
        for c, got in zip(clients, received, strict=True):
            got += c.collect(quiet_s=0.1)
            answered.append({s.command_seq for _, s in samples(got)})
        assert answered[0] == answered[1]  # the same seed loses the same datagrams
        assert 0.10 * n < len(answered[0]) < 0.45 * n  # (1 − 0.5)² = 25 % get through
        for a, got, sent in zip(agents, received, requests, strict=True):
            code, stopped = a.terminate()
            assert (code, stopped["reason"]) == (0, "SIGTERM")
            counts = stopped["counters"]
            assert counts["samples"] == len(samples(got))
            # one hello attempted per request that got in, one sample per command
            requests_in = (counts["samples"] + counts["hellos"] + counts["dropped_out"]
                           - counts["commands"])
            assert counts["dropped_in"] + counts["commands"] + requests_in == n + sent
            assert 0.35 * (n + sent) < counts["dropped_in"] < 0.65 * (n + sent)
    finally:
        for c in clients:
            c.close()
        for a in agents:
            a.close()


def test_delay_sends_every_datagram_late_without_blocking() -> None:
    agent = Agent("--delay-ms", "20")
    client = Client(agent.port, KEY)
    try:
        agent.start()
        client.request()
        hello = client.recv()
        assert isinstance(hello, Hello)
        # causal bounds on the one monotonic clock of this machine: a datagram stamped by the
        # agent at T leaves at T + 20 ms or later, so it is here later still (how much later
        # is the scheduler's: a benchmark figure; agent.injection.DelayLine's own test shows the
        # queue's timing on a fake clock)
        assert time.monotonic_ns() - hello.timestamp_ns >= DELAY_NS  # the hello too is late
        received = []
        for _ in paced(0.005, 0.1):
            client.send()
            received += client.collect()
        received += client.collect(quiet_s=0.15)
        got = samples(received)
        assert [s.command_seq for _, s in got] == list(range(2, 22))
        assert all(round(t * 1e9) - s.timestamp_ns >= DELAY_NS - CLOCK_SLACK_NS for t, s in got)
        assert agent.terminate()[0] == 0
    finally:
        client.close()
        agent.close()


def test_a_stall_freezes_the_agent_once_then_the_watchdog_notices() -> None:
    agent = Agent("--stall-after", "0.2", "--stall-ms", "100")
    client = Client(agent.port, KEY)
    try:
        agent.start()
        client.hello()
        received = []
        for _ in paced(0.001, 0.6):
            client.send(0.1, enable=True)
            received += client.collect()
        client.send()
        received += client.collect(quiet_s=0.1)
        got = samples(received)
        # the agent's stamps (its clock): the frozen 100 ms lie between two samples
        stamps = np.array([s.timestamp_ns for _, s in got])
        widest = int(np.argmax(np.diff(stamps)))
        assert stamps[widest + 1] - stamps[widest] >= 100 * NS_PER_MS
        after = got[widest + 1][1]
        assert after.watchdog_tripped  # the watchdog found the 100 ms gap after the stall
        states = [agent.wait_for(s)[1] for s in ("stall", "stall", "watchdog_trip",
                                                 "commanding")]
        assert (states[0]["phase"], states[0]["stall_ms"]) == ("start", 100.0)
        # the session's first command scheduled the stall
        session = next(line for _, line in agent.seen if line["state"] == "session")
        assert states[0]["t"] - session["t"] >= 0.2 - LOG_T_SLACK_S
        assert states[1]["phase"] == "end" and states[1]["stalled_ms"] >= 100.0
        assert 50 <= states[1]["counters"]["stalled"] <= 150  # commands sent meanwhile
        assert states[2]["since_ms"] >= 100.0
        code, stopped = agent.terminate()
        assert code == 0 and stopped["counters"]["stalled"] == states[1]["counters"]["stalled"]
    finally:
        client.close()
        agent.close()


def test_run_agent_in_process_stops_on_its_stop_event() -> None:
    log = io.StringIO()
    stop = threading.Event()
    result: list[int] = []
    backend = VirtualBackend(RigConfig(), seed=0, truth=False)
    thread = threading.Thread(target=lambda: result.append(
        run_agent(backend, "127.0.0.1", 0, key=KEY, faults=Faults(), log=log, stop_event=stop)))
    thread.start()
    client = None
    try:
        deadline = time.monotonic() + 10
        while not log.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
        listening = json.loads(log.getvalue().splitlines()[0])
        assert listening["state"] == "listening" and listening["port"] > 0  # port 0: any
        client = Client(listening["port"], KEY)
        assert client.hello().truth is None  # truth=False
    finally:
        stop.set()
        thread.join(timeout=5)
        if client is not None:
            client.close()
    assert not thread.is_alive() and result == [0]
    lines = [json.loads(text) for text in log.getvalue().splitlines()]
    assert [line["state"] for line in lines] == ["listening", "session", "idle", "stopped"]
    assert lines[-1]["reason"] == "stop_event"
    assert lines[-1]["counters"]["commands"] == lines[-1]["counters"]["samples"] == 1


# --- command line -----------------------------------------------------------------------


@pytest.mark.parametrize(("options", "named"), [
    (["--virtual", "--port", "70000"], "port"),
    (["--virtual", "--port", "nine"], "port"),
    (["--virtual", "--drop", "1"], "drop"),
    (["--virtual", "--drop", "-0.1"], "drop"),
    (["--virtual", "--delay-ms", "1001"], "delay_ms"),
    (["--virtual", "--stall-ms", "100"], "stall_ms"),
    (["--virtual", "--stall-after", "1"], "stall_after_s"),
    (["--virtual", "--stall-after", "1", "--stall-ms", "0"], "stall_ms"),
    (["--virtual", "--seed", "-1"], "seed"),
    (["--virtual", "--rig-file", "/nonexistent/rig.toml"], "rig_file"),
    (["--sysfs", "board.toml", "--rig-file", "rig.toml"], "rig_file"),
    (["--virtual", "--sysfs", "board.toml"], "--sysfs"),
    ([], "--virtual"),
])
def test_bad_options_exit_2_with_one_line(options: list[str], named: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["agent", *options]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and named in err, err


def test_a_port_in_use_exits_2_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert main(["agent", "--virtual", "--port", str(port), "--key", str(KEY_FILE)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert f"port: cannot bind UDP 127.0.0.1:{port}" in err


def test_a_bad_option_in_a_real_process_prints_no_traceback() -> None:
    done = subprocess.run([sys.executable, "-m", "server.cli", "agent", "--virtual",
                           "--drop", "2"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr == "quartercar: error: drop: must be >= 0 and < 1, got 2\n"


def test_the_docs_describe_every_option_state_and_counter() -> None:
    doc = DOC.read_text(encoding="utf-8")
    commands = argparse.ArgumentParser().add_subparsers()
    agent = add_agent_parser(lambda name, handler, help_text: commands.add_parser(name))
    options = [o for action in agent._actions for o in action.option_strings
               if o.startswith("--") and o != "--help"]
    assert len(options) == 14
    for option in options:
        assert f"| `{option}" in doc, f"{option} is not in the options table of docs/agents.md"
    for state in LOG_STATES:
        assert f"### `{state}`" in doc, f"log state {state} has no section in docs/agents.md"
    for counter in dataclasses.fields(Counters):
        assert f"| `{counter.name}` |" in doc, f"counter {counter.name} is not documented"
    assert "## The sysfs board agent\n\nSee docs/board-agent.md.\n" in doc
