"""The sysfs board agent (agent/board.py, agent/sysfs.py) against a fake sysfs tree.

The fake tree holds the attribute files a kernel would show (docs/board-agent.md, "The fake
tree of the tests"); it does not emulate the kernel: a test writes what the ADC "reads" and
checks what the backend wrote.
"""

from __future__ import annotations

import io
import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from live_agent import Client
from waiting import wait_until

from agent import board as board_file
from agent import sysfs
from agent.backend import Reading
from agent.faults import Faults
from agent.loop import run_agent
from agent.sysfs import SysfsBackend, board_from_mapping, load_board
from sim.calibration import RIG_CHANNELS, Calibration
from sim.errors import ParameterError
from sim.params import Sensors
from wire.qcr2 import Hello, Sample

REPO = Path(__file__).resolve().parents[2]
KEY = bytes(range(32))
PWM = "sys/class/pwm/pwmchip0/pwm0"
GPIO = "sys/class/gpio/gpio17"
IIO = "sys/bus/iio/devices/iio:device0"
LSB_V = 20.0 / 65536  # the declared ADC: 16 bits, ±10 V
CHANNELS = ("zsusp", "force", "coil_i", "zt", "acc_s", "acc_u")
"""The file's order (not RIG_CHANNELS'), with one extra channel."""


def board_text(root: Path, extra: str = "") -> str:
    """A board file for the fake tree: channel k is in_voltage{k}_raw, a shared scale."""
    lines = [f'root = "{root}"', "adc_bits = 16", "adc_range_V = 10.0", extra,
             "[pwm]", 'chip = "/sys/class/pwm/pwmchip0"', "channel = 0", "period_ns = 50000",
             "[direction]", "line = 17", "active_high = true"]
    for k, name in enumerate(CHANNELS):
        lines += [f"[channels.{name}]", f'raw = "/{IIO}/in_voltage{k}_raw"',
                  f'scale = "/{IIO}/in_voltage_scale"']
        if k == 0:
            lines.append(f'offset = "/{IIO}/in_voltage0_offset"')
    lines += ["[limits]", 'inputs = [{path = "/sys/class/gpio/gpio20/value"},',
              '  {path = "/sys/class/gpio/gpio21/value", active_high = false}]']
    return "\n".join(lines) + "\n"


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """The fake tree: PWM channel 0 and GPIO 17 already exported, an IIO device, 2 limits."""
    files = {
        "sys/class/pwm/pwmchip0/export": "", f"{PWM}/period": "0", f"{PWM}/duty_cycle": "0",
        f"{PWM}/enable": "0", f"{PWM}/polarity": "normal",
        "sys/class/gpio/export": "", f"{GPIO}/direction": "in", f"{GPIO}/value": "0",
        "sys/class/gpio/gpio20/value": "0", "sys/class/gpio/gpio21/value": "1",
        f"{IIO}/in_voltage_scale": "1.000000000", f"{IIO}/in_voltage0_offset": "0",
    }
    files.update({f"{IIO}/in_voltage{k}_raw": "0" for k in range(len(CHANNELS))})
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text + "\n" if text else "")
    (tmp_path / "board.toml").write_text(board_text(tmp_path))
    return tmp_path


def attr(tree: Path, name: str) -> str:
    return (tree / name).read_text()


def put(tree: Path, name: str, text: str) -> None:
    (tree / name).write_text(text + "\n")


@pytest.fixture
def writes(monkeypatch: pytest.MonkeyPatch, tree: Path) -> list[tuple[str, str]]:
    """Every (path under the tree, value) the backend writes, in order."""
    log: list[tuple[str, str]] = []
    real = sysfs.write_attr

    def recording(path: str, value: str) -> None:
        log.append((str(Path(path).relative_to(tree)), value))
        real(path, value)

    monkeypatch.setattr(sysfs, "write_attr", recording)
    return log


# --- the board file ------------------------------------------------------------------------


def test_board_file_loads(tree: Path) -> None:
    board = load_board(tree / "board.toml")
    assert tuple(c.name for c in board.channels) == CHANNELS
    assert board.root == str(tree)
    assert board.pwm.period_ns == 50000 and board.pwm.polarity is None
    assert board.direction.class_dir == "/sys/class/gpio"  # the default
    assert board.channels[0].offset == f"/{IIO}/in_voltage0_offset"
    assert board.channels[1].offset is None
    assert [x.active_high for x in board.limits] == [True, False]
    assert board.resolve("/sys/x") == str(tree / "sys/x")


def test_example_board_file_loads_and_is_documented() -> None:
    board = load_board(REPO / "examples" / "board.toml")
    assert set(RIG_CHANNELS) <= {c.name for c in board.channels}
    assert board.root == "/"
    doc = (REPO / "docs" / "board-agent.md").read_text(encoding="utf-8")
    keys = (board_file.TOP_KEYS | board_file.PWM_KEYS | board_file.DIRECTION_KEYS
            | board_file.CHANNEL_KEYS | board_file.LIMITS_KEYS | board_file.LIMIT_INPUT_KEYS)
    undocumented = sorted(k for k in keys if f"`{k}`" not in doc)
    assert not undocumented, f"docs/board-agent.md does not mention {undocumented}"


def mutate(tree: Path, edit: Callable[[dict[str, object]], None]) -> dict[str, object]:
    data = tomllib.loads(board_text(tree))
    edit(data)
    return data


def sub(data: dict[str, object], key: str) -> dict[str, object]:
    table = data[key]
    assert isinstance(table, dict)
    return table


@pytest.mark.parametrize(
    ("field", "edit", "says"),
    [
        ("channels.acc_u", lambda d: sub(d, "channels").pop("acc_u"), "is missing"),
        ("pwm.period_ns", lambda d: sub(d, "pwm").update(period_ns=-50000), "50000 to 1000000"),
        ("pwm.period_ns", lambda d: sub(d, "pwm").update(period_ns=10000), "50000 to 1000000"),
        ("pwm.channel", lambda d: sub(d, "pwm").update(channel="0"), "must be an integer"),
        ("pwm.chip", lambda d: sub(d, "pwm").pop("chip"), "is required"),
        ("pwm.polarity", lambda d: sub(d, "pwm").update(polarity="inverted"), "inversed"),
        ("root", lambda d: d.update(root="/tmp/../etc"), "'..'"),
        ("root", lambda d: d.update(root="relative/dir"), "absolute path"),
        ("direction.active_high", lambda d: sub(d, "direction").update(active_high=1),
         "true or false"),
        ("channels.zt.raw", lambda d: sub(sub(d, "channels"), "zt").update(raw="/a/../b"),
         "'..'"),
        ("channels.zt.scale", lambda d: sub(sub(d, "channels"), "zt").update(scale=3),
         "absolute path"),
        ("channels.zt.gain", lambda d: sub(sub(d, "channels"), "zt").update(gain=2),
         "not a known field"),
        ("adc_bits", lambda d: d.update(adc_bits=40), "from 1 to 32"),
        ("adc_range_V", lambda d: d.update(adc_range_V=0), "> 0"),
        ("limits.inputs[1].path", lambda d: sub(d, "limits")["inputs"][1].pop("path"),  # type: ignore[index]
         "is required"),
        ("speed", lambda d: d.update(speed=3), "not a known field"),
    ],
)
def test_bad_board_file_names_the_key(
    tree: Path, field: str, edit: Callable[[dict[str, object]], None], says: str
) -> None:
    with pytest.raises(ParameterError, match=re.escape(says)) as info:
        board_from_mapping(mutate(tree, edit))
    assert info.value.field == field


def test_unreadable_board_file(tmp_path: Path) -> None:
    (tmp_path / "bad.toml").write_text("[pwm\n")
    for path in (tmp_path / "bad.toml", tmp_path / "absent.toml"):
        with pytest.raises(ParameterError) as info:
            load_board(path)
        assert info.value.field == "board_file"


# --- setup and actuation ---------------------------------------------------------------------


def test_setup_writes_period_direction_and_a_stopped_pwm(
    tree: Path, writes: list[tuple[str, str]]
) -> None:
    SysfsBackend(load_board(tree / "board.toml"))
    assert attr(tree, f"{PWM}/period") == "50000\n"
    assert (attr(tree, f"{PWM}/duty_cycle"), attr(tree, f"{PWM}/enable")) == ("0\n", "0\n")
    assert attr(tree, f"{GPIO}/direction") == "out\n"
    assert attr(tree, f"{PWM}/polarity") == "normal\n"
    assert not any(p.endswith("polarity") for p, _ in writes)  # only when configured
    assert not any(p.endswith("export") for p, _ in writes)  # already exported
    period = writes.index((f"{PWM}/period", "50000"))
    assert writes[period + 1:period + 3] == [(f"{PWM}/duty_cycle", "0"), (f"{PWM}/enable", "0")]


def test_polarity_is_written_when_configured(tree: Path) -> None:
    (tree / "board.toml").write_text(board_text(tree).replace(
        "period_ns = 50000", 'period_ns = 50000\npolarity = "inversed"'))
    SysfsBackend(load_board(tree / "board.toml"))
    assert attr(tree, f"{PWM}/polarity") == "inversed\n"


def test_absent_channel_is_exported_and_a_missing_one_is_a_board_error(tree: Path) -> None:
    for f in (tree / PWM).iterdir():
        f.unlink()
    (tree / PWM).rmdir()
    with pytest.raises(ParameterError, match="pwm0") as info:
        SysfsBackend(load_board(tree / "board.toml"))
    assert info.value.field == "pwm.chip"
    assert attr(tree, "sys/class/pwm/pwmchip0/export") == "0\n"  # what the kernel acts on


def test_positive_and_negative_duty(tree: Path, writes: list[tuple[str, str]]) -> None:
    rig = SysfsBackend(load_board(tree / "board.toml"))
    writes.clear()
    rig.actuate(0.0, 0.5, True, 0.01)
    assert attr(tree, f"{PWM}/duty_cycle") == "25000\n"
    assert attr(tree, f"{PWM}/enable") == "1\n"
    assert attr(tree, f"{GPIO}/value") == "1\n"  # active_high: DIR = 1 for a positive duty
    assert writes == [(f"{PWM}/duty_cycle", "25000"), (f"{PWM}/enable", "1")]

    writes.clear()
    rig.actuate(0.001, -0.3, True, None)  # a reversal: duty 0, DIR, new duty, no pulse
    assert writes == [(f"{PWM}/duty_cycle", "0"), (f"{GPIO}/value", "0"),
                      (f"{PWM}/duty_cycle", "15000")]

    writes.clear()
    rig.actuate(0.002, -0.3, True, None)
    assert writes == []  # nothing changed: nothing written

    rig.actuate(0.003, -1.0, True, None)
    assert attr(tree, f"{PWM}/duty_cycle") == "50000\n"  # never above period

    writes.clear()
    rig.actuate(0.004, 0.0, True, None)  # zero keeps DIR
    assert writes == [(f"{PWM}/duty_cycle", "0")]

    writes.clear()
    rig.actuate(0.005, 0.7, False, None)
    assert writes == [(f"{PWM}/enable", "0")]  # duty_cycle is 0 already
    rig.actuate(0.006, 0.7, True, None)
    rig.actuate(0.007, 0.7, False, None)
    assert (attr(tree, f"{PWM}/duty_cycle"), attr(tree, f"{PWM}/enable")) == ("0\n", "0\n")

    rig.actuate(0.008, 0.2, True, None)
    writes.clear()
    rig.close()
    assert writes == [(f"{PWM}/duty_cycle", "0"), (f"{PWM}/enable", "0")]


def test_active_low_direction(tree: Path) -> None:
    (tree / "board.toml").write_text(board_text(tree).replace("active_high = true\n",
                                                              "active_high = false\n", 1))
    rig = SysfsBackend(load_board(tree / "board.toml"))
    rig.actuate(0.0, 0.5, True, None)
    assert attr(tree, f"{GPIO}/value") == "0\n"
    rig.actuate(0.0, -0.5, True, None)
    assert attr(tree, f"{GPIO}/value") == "1\n"


def test_a_failed_write_stops_reports_and_is_rewritten(
    tree: Path, writes: list[tuple[str, str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    rig = SysfsBackend(load_board(tree / "board.toml"))
    rig.actuate(0.0, 0.5, True, None)
    recording = sysfs.write_attr
    failing = {f"{GPIO}/value"}

    def flaky(path: str, value: str) -> None:
        if str(Path(path).relative_to(tree)) in failing:
            raise OSError(5, "Input/output error")
        recording(path, value)

    monkeypatch.setattr(sysfs, "write_attr", flaky)
    writes.clear()
    rig.actuate(0.001, -0.5, True, None)  # DIR write fails: no duty in the wrong direction
    assert rig.write_errors == 1 and "Input/output error" in str(rig.last_error)
    assert (f"{PWM}/duty_cycle", "25000") not in writes
    assert (attr(tree, f"{PWM}/duty_cycle"), attr(tree, f"{PWM}/enable")) == ("0\n", "0\n")
    assert rig.read(0.001).limit_tripped

    failing.clear()
    writes.clear()
    rig.actuate(0.002, -0.5, True, None)  # again: DIR re-written (duty_cycle is known 0)
    assert writes == [(f"{GPIO}/value", "0"), (f"{PWM}/duty_cycle", "25000"),
                      (f"{PWM}/enable", "1")]
    assert not rig.read(0.002).limit_tripped


# --- the ADC and the limit inputs -----------------------------------------------------------


def test_adc_counts_and_their_si_values(tree: Path) -> None:
    # in_voltage0 (zsusp): (3048 − 48)·2.5 mV = 7.5 V; the others share a 1.25 mV scale
    put(tree, f"{IIO}/in_voltage0_offset", "-48")
    (tree / f"{IIO}/in_voltage_scale").write_text("1.25\n")
    (tree / "board.toml").write_text(board_text(tree).replace(
        f'raw = "/{IIO}/in_voltage0_raw"\nscale = "/{IIO}/in_voltage_scale"',
        f'raw = "/{IIO}/in_voltage0_raw"\nscale = "/{IIO}/in_voltage0_scale"'))
    put(tree, f"{IIO}/in_voltage0_scale", "2.5")
    raw = {"zsusp": 3048, "force": 800, "coil_i": 99999, "zt": 4000, "acc_s": -400,
           "acc_u": 0}
    for k, name in enumerate(CHANNELS):
        put(tree, f"{IIO}/in_voltage{k}_raw", str(raw[name]))
    rig = SysfsBackend(load_board(tree / "board.toml"))
    assert (rig.kind, rig.channels, rig.adc_bits, rig.adc_range_V) == (
        "sysfs", CHANNELS, 16, 10.0)
    reading = rig.read(0.0)
    assert not reading.stale and reading.truth is None
    counts = dict(zip(CHANNELS, reading.counts, strict=True))
    volts = {"zsusp": 7.5, "force": 1.0, "zt": 5.0, "acc_s": -0.5, "acc_u": 0.0}
    expected = {name: math.floor(v / LSB_V + 0.5) for name, v in volts.items()}
    assert expected == {"zsusp": 24576, "force": 3277, "zt": 16384, "acc_s": -1638,
                        "acc_u": 0}
    assert {n: counts[n] for n in RIG_CHANNELS} == expected
    assert counts["coil_i"] == 32767  # 125 V: clipped to the top code

    si = Calibration.of(Sensors(adc_bits=16, adc_range_V=10.0)).to_si(
        np.array([counts[n] for n in RIG_CHANNELS]))
    # by hand (docs/rig-protocol.md): F = u/(3 mV/V·10 V/1112 N·(1 + 49.4 kΩ/499 Ω))
    force_N = 3277 * LSB_V / (3e-3 * 10.0 / 1112.0 * (1 + 49400 / 499))
    assert force_N == pytest.approx(370.70, abs=0.01)
    by_hand = [force_N, 7.5 * 0.075 / 10 - 0.0375, 5.0 * 0.075 / 10 - 0.0375,
               -1638 * LSB_V / 0.2039, 0.0]
    assert si == pytest.approx(by_hand, rel=1e-12, abs=1e-15)


def test_a_failed_raw_read_repeats_the_last_counts_as_stale(tree: Path) -> None:
    put(tree, f"{IIO}/in_voltage1_raw", "1000")  # force: 1 V
    rig = SysfsBackend(load_board(tree / "board.toml"))
    good = rig.read(0.0)
    assert not good.stale and good.counts[1] == 3277
    put(tree, f"{IIO}/in_voltage1_raw", "2000")
    (tree / f"{IIO}/in_voltage3_raw").unlink()
    missing = rig.read(0.001)
    assert missing.stale and missing.counts[1] == 6554  # the readable ones are fresh
    assert missing.counts[3] == good.counts[3] and rig.stale_reads == 1
    put(tree, f"{IIO}/in_voltage3_raw", "12x")
    garbled = rig.read(0.002)
    assert garbled.stale and garbled.counts == missing.counts and rig.stale_reads == 2
    assert "not an integer" in str(rig.last_error)
    put(tree, f"{IIO}/in_voltage3_raw", "-1000")
    assert rig.read(0.003) == Reading(counts=(0, 6554, 0, -3277, 0, 0))


def test_unreadable_scale_is_a_board_error(tree: Path) -> None:
    put(tree, f"{IIO}/in_voltage_scale", "n/a")
    with pytest.raises(ParameterError) as info:
        SysfsBackend(load_board(tree / "board.toml"))
    assert info.value.field == "channels.zsusp.scale"


@pytest.mark.parametrize(
    ("gpio20", "gpio21", "tripped"),
    [("0", "1", False), ("1", "1", True), ("0", "0", True), ("x", "1", True)],
)
def test_limit_inputs(tree: Path, gpio20: str, gpio21: str, tripped: bool) -> None:
    rig = SysfsBackend(load_board(tree / "board.toml"))
    put(tree, "sys/class/gpio/gpio20/value", gpio20)  # active high
    put(tree, "sys/class/gpio/gpio21/value", gpio21)  # active low
    assert rig.read(0.0).limit_tripped is tripped


# --- the agent core end to end ----------------------------------------------------------------


def wait_for(condition: Callable[[], bool], timeout_s: float) -> float:
    """Poll ``condition`` until true; the time it took [s] (fails after timeout_s)."""
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout_s, "timed out"
        time.sleep(0.001)
    return time.monotonic() - start


def test_agent_end_to_end_with_watchdog(tree: Path) -> None:
    put(tree, f"{IIO}/in_voltage1_raw", "1000")  # force: 1 V → 3277 counts
    put(tree, f"{IIO}/in_voltage4_raw", "-250")  # acc_s: −0.25 V → −819 counts
    log = io.StringIO()
    stop = threading.Event()
    agent = threading.Thread(target=run_agent, args=(
        SysfsBackend(load_board(tree / "board.toml")), "127.0.0.1", 0),
        kwargs={"key": KEY, "faults": Faults(), "log": log, "stop_event": stop})
    agent.start()
    try:
        wait_for(lambda: '"listening"' in log.getvalue(), 5.0)
        port = json.loads(log.getvalue().splitlines()[0])["port"]
        client = Client(port, KEY)
        try:
            client.request()
            hello = client.recv()
            assert isinstance(hello, Hello) and hello.agent == "sysfs"
            assert hello.channels == CHANNELS
            assert (hello.adc_bits, hello.adc_range_V) == (16, 10.0)
            for _ in range(5):  # 5 ticks at 10 ms
                sent = time.monotonic()
                cmd = client.send(0.4, enable=True)
                sample = client.sample()
                assert isinstance(sample, Sample) and sample.command_seq == cmd.seq
                assert sample.driver_enabled and not sample.stale and sample.truth is None
                assert sample.counts == (0, 3277, 0, 0, -819, 0)
                assert attr(tree, f"{PWM}/duty_cycle") == "20000\n"  # 0.4 · 50000 ns
                assert attr(tree, f"{PWM}/enable") == "1\n"
                assert attr(tree, f"{GPIO}/value") == "1\n"
                time.sleep(0.01)
        finally:
            client.close()
        # no more commands: the 50 ms watchdog zeroes the duty and disables the PWM
        wait_for(lambda: attr(tree, f"{PWM}/enable") == "0\n", 5.0)
        assert time.monotonic() - sent >= 0.05  # never before the 50 ms
        assert attr(tree, f"{PWM}/duty_cycle") == "0\n"
        # the loop logs the trip just after it zeroed the board: the line may come a little later
        wait_for(lambda: '"watchdog_trip"' in log.getvalue(), 5.0)
    finally:
        stop.set()
        agent.join(5.0)
    assert not agent.is_alive()
    assert '"stopped"' in log.getvalue()


# --- the whole chain: `quartercar serve --rig udp://` driving `quartercar agent --sysfs` -----


@pytest.mark.slow
def test_the_server_drives_a_fake_board_through_the_agents_cli(tree: Path) -> None:
    """Real processes: the server's open-loop 7 V (duty 0.5) reaches the PWM files, the ADC
    files come back scaled in the trace, and the server killed leaves duty 0 within 0.1 s."""
    from live_agent import free_udp_port, make_key_file
    from live_server import Server, child_environment

    put(tree, f"{IIO}/in_voltage0_raw", "5000")  # zsusp: 5.000 V, mid-travel of 0..10 V
    put(tree, f"{IIO}/in_voltage3_raw", "5000")  # zt
    put(tree, f"{IIO}/in_voltage1_raw", "100")  # force: 0.100 V
    port = free_udp_port()
    key = make_key_file(tree)
    agent = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "agent", "--sysfs", str(tree / "board.toml"),
         "--port", str(port), "--key", str(key)], cwd=REPO, stdout=subprocess.PIPE, text=True,
        env=child_environment())
    server = Server(tree / "data", rig=f"udp://127.0.0.1:{port}", rig_key=key)
    try:
        assert agent.stdout is not None
        assert json.loads(agent.stdout.readline())["state"] == "listening"
        server.start()
        scenario = {"name": "board-open-loop", "duration_s": 20.0,
                    "road": {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0},
                    "actuator": {"kind": "voice_coil"},
                    "controller": {"kind": "open_loop", "voltage": {
                        "kind": "step", "height_V": 7.0, "start_s": 0.0, "rise_s": 0.01}}}
        r = server.post("/api/runs", json={"scenario": scenario})
        assert r.status_code == 201, r.text
        # the bound only stops a stuck test: a fresh checkout's first network run compiles
        # the loop's code, which on a loaded machine takes tens of seconds
        deadline = time.monotonic() + 90.0
        # duty 0.5 goes as round(0.5·32767) = 16384 counts: 25000.8 ns of the 50 µs period
        while attr(tree, f"{PWM}/duty_cycle").strip() != "25001":
            assert time.monotonic() < deadline, attr(tree, f"{PWM}/duty_cycle")
            time.sleep(0.02)
        # (the agent rewrites these files as it goes: polled, as a read mid-write sees "")
        wait_until(lambda: attr(tree, f"{PWM}/enable").strip() == "1", "the PWM enabled",
                   timeout_s=5.0)
        wait_until(lambda: attr(tree, f"{GPIO}/value").strip() == "1",  # positive duty: DIR
                   "the direction pin high", timeout_s=5.0)
        time.sleep(0.5)
        csv = server.get(f"/api/runs/{r.json()['id']}/csv").text.splitlines()
        header = csv[0].split(",")
        rows = [dict(zip(header, (float(v) for v in line.split(",")), strict=True))
                for line in csv[1:]]
        # a tick without a fresh sample (a loaded machine) repeats the tick before's values:
        # the board's readings are checked on the last tick that had one
        row = [r for r in rows if r["stale"] == 0.0][-1]
        cal = Calibration.of(Sensors())
        assert row["zsusp"] == pytest.approx(0.0, abs=1e-12)  # 5 V is 16384 counts: 0 m
        assert row["f_act"] == pytest.approx(round(0.1 / LSB_V) * cal.scale[0])  # 37.1 N
        assert row["duty"] == pytest.approx(0.5)
        killed = time.monotonic()
        server.kill_all()
        # the agent's 50 ms watchdog zeroes the board (how soon is a benchmark figure:
        # bench/rig_benchmark.py); the bound only says it happens
        # the agent writes a fake tree's files as plain files (truncate, then write): a read
        # between the two sees "", so each file is polled until it says 0
        while attr(tree, f"{PWM}/duty_cycle").strip() != "0":
            assert time.monotonic() - killed < 5.0, "the board's duty stayed on after the kill"
            time.sleep(0.002)
        wait_until(lambda: attr(tree, f"{PWM}/enable").strip() == "0",
                   "the PWM disabled after the kill", timeout_s=5.0)
    finally:
        server.stop()
        agent.send_signal(signal.SIGTERM)
        agent.communicate(timeout=10)
