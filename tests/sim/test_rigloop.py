"""The measured control loop: what a rig can run, a closed loop with the virtual rig in
simulated time against the in-process simulator, the row's relations, the road one period
ahead, stale samples, limits, e-stop and failure."""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import pytest
from scipy import signal

from sim.errors import ParameterError
from sim.estimator import Q_ROAD_DEFAULT_M2_PER_S, design_estimator, update_nonlinear
from sim.params import RigConfig
from sim.plant import mechanics_vector
from sim.presets import preset
from sim.rigloop import RIG_COLUMNS, RIG_EXTRA_COLUMNS, MeasuredLoop, check_rig_scenario
from sim.scenario import Scenario, scenario_from_mapping
from sim.simulator import COLUMNS, Trace, simulate
from sim.virtualrig import VirtualRig

RIG = RigConfig()
COL = {name: i for i, name in enumerate(RIG_COLUMNS)}
TRUTH = RIG_EXTRA_COLUMNS[1:]
FLAT = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}
# 7 V on the coil after a 10 ms rise: duty 0.5 from tick 10 on
SEVEN_VOLTS = {"kind": "open_loop", "voltage": {"kind": "step", "height_V": 7.0,
                                                "start_s": 0.0, "rise_s": 0.01}}
AT_REST = np.zeros(5)  # [F, zsusp, zt, acc_s, acc_u] of a rig at rest


def scenario(**changes: Any) -> Scenario:
    values: dict[str, Any] = {"road": FLAT, "controller": SEVEN_VOLTS,
                              "actuator": {"kind": "voice_coil"}, "duration_s": 0.2}
    values.update(changes)
    return scenario_from_mapping(values)


def bump_scenario(name: str) -> Scenario:
    """bump-passive with the voice coil in circuit (at 0 V), or bump-lqr-actuator."""
    values = preset(name)
    if name == "bump-passive":
        values["actuator"] = {"kind": "voice_coil"}
    return scenario_from_mapping(values)


@functools.cache
def closed_loop(name: str) -> tuple[MeasuredLoop, np.ndarray]:
    """MeasuredLoop and VirtualRig in simulated time, as the agent answers the server: command
    k arrives, the rig advances the period since command k − 1 with that command's voltage
    and ramps to this command's road setpoint, then drives the new duty and reads the sample
    tick k + 1 will use (the first command only starts the agent's clock)."""
    s = bump_scenario(name)
    loop = MeasuredLoop(s, RIG)
    rig = VirtualRig(RIG, seed=s.seed)
    period = s.period_s
    values = rig.calibration.to_si(rig.read(0.0))
    loop.hold(values)
    rows = []
    for k in range(s.ticks):
        rows.append(loop.step_measured(values, rig.truth()))
        if k > 0:
            rig.advance(period, loop.road_setpoint(k))
        rig.drive(loop.duty * rig.supply_voltage_V, loop.driver_enabled)
        values = rig.calibration.to_si(rig.read(k * period))
    return loop, np.array(rows)


@functools.cache
def in_process(name: str) -> Trace:
    """The simulator's run of the same test; LQR on the estimate, as on a rig."""
    values = bump_scenario(name).to_mapping()
    if values["controller"]["kind"] == "lqr":
        values["controller"]["state"] = "estimated"
    trace, _ = simulate(scenario_from_mapping(values), RIG)
    return trace


# -- what a rig can run ----------------------------------------------------------------------


@pytest.mark.parametrize(("controller", "actuator", "field"), [
    ({"kind": "passive"}, {"kind": "ideal"}, "actuator.kind"),
    ({"kind": "lqr"}, {"kind": "ideal"}, "actuator.kind"),
    ({"kind": "lqr", "state": "true"}, {"kind": "voice_coil"}, "controller.state"),
    ({"kind": "skyhook", "state": "true"}, {"kind": "voice_coil"}, "controller.state"),
])
def test_refuses_an_ideal_actuator_and_the_true_state(controller: dict[str, Any],
                                                       actuator: dict[str, Any],
                                                       field: str) -> None:
    s = scenario(controller=controller, actuator=actuator)
    with pytest.raises(ParameterError) as err:
        check_rig_scenario(s)
    assert err.value.field == field
    with pytest.raises(ParameterError, match=field):
        MeasuredLoop(s, RIG)


@pytest.mark.parametrize("controller", [
    {"kind": "passive"}, {"kind": "lqr"}, {"kind": "lqr", "state": "estimated"},
    {"kind": "skyhook"}, SEVEN_VOLTS,
])
def test_accepts_what_a_rig_can_run(controller: dict[str, Any]) -> None:
    s = scenario(controller=controller)
    check_rig_scenario(s)
    loop = MeasuredLoop(s, RIG)
    # LQR and skyhook act on the estimate on a rig, given or not
    assert loop.estimated == (controller["kind"] in ("lqr", "skyhook"))


# -- a closed loop with the virtual rig --------------------------------------------------------


@pytest.mark.parametrize("name", ["bump-passive", "bump-lqr-actuator"])
def test_closed_loop_follows_the_simulator(name: str) -> None:
    loop, rows = closed_loop(name)
    s = loop.scenario
    trace = in_process(name)
    assert loop.status == "finished" and not loop.events
    assert len(rows) == s.ticks == len(trace.data)
    np.testing.assert_array_equal(rows[:, COL["t"]], np.arange(s.ticks) / s.control_rate_hz)
    assert loop.stale_ticks == 0 and np.all(rows[:, COL["stale"]] == 0.0)
    z = trace.column("zsusp")
    peak = np.abs(z).max()
    assert peak > 5e-3  # measured 8.17 mm (passive), 8.75 mm (LQR)
    # The measured deflection against the simulator's true one: the loop acts one tick later
    # (the sample answering command k is used at tick k + 1) and sees sensor noise.
    # Measured: 0.90 % (passive), 1.21 % (LQR) of peak.
    err = np.abs(rows[:, COL["zsusp"]] - z).max() / peak
    assert err < 0.05, err
    # the rig's own truth is closer still: measured 0.16 %, 0.94 %
    err_true = np.abs(rows[:, COL["zsusp_true"]] - z).max() / peak
    assert err_true < 0.05, err_true
    # the road reached the rig: zt follows the simulator's too (tire deflection peak ~mm)
    zt = trace.column("zt")
    assert np.abs(rows[:, COL["zt"]] - zt).max() < 0.05 * np.abs(zt).max()


def test_lqr_on_the_rig_pushes_as_in_the_simulator() -> None:
    # the closed loop is not trivially passive: during the bump the coil's force
    # (Kf·i, the rig's truth) follows the simulator's
    _, rows = closed_loop("bump-lqr-actuator")
    trace = in_process("bump-lqr-actuator")
    t = rows[:, COL["t"]]
    bump = (t >= 0.5) & (t < 0.8)
    force = RIG.actuator.force_constant_N_per_A * rows[bump, COL["i_coil_true"]]
    expected = trace.column("f_act")[bump]
    assert np.abs(expected).max() > 10.0  # measured 14.3 N; the rig's 14.7 N
    assert np.abs(force).max() == pytest.approx(np.abs(expected).max(), rel=0.1)
    assert np.corrcoef(force, expected)[0, 1] > 0.9  # measured 0.980
    assert np.abs(rows[:, COL["duty"]]).max() > 0.1


def test_row_relations() -> None:
    loop, rows = closed_loop("bump-lqr-actuator")
    c = {name: rows[:, i] for name, i in COL.items()}
    np.testing.assert_array_equal(c["zu"], c["zr"] - c["zt"])  # zt = zr − zu
    np.testing.assert_array_equal(c["zs"], c["zu"] - c["zsusp"])  # zsusp = zu − zs
    for name in ("zsusp", "zt", "acc_s", "acc_u"):  # the measured channels, as they came
        np.testing.assert_array_equal(c[name], c[f"{name}_meas"])
    np.testing.assert_array_equal(c["v_coil"], c["duty"] * RIG.actuator.supply_voltage_V)
    np.testing.assert_allclose(c["f_tire"], RIG.mechanics.tire_stiffness_N_per_m * c["zt"],
                               rtol=1e-15)
    assert np.all(np.isnan(c["zsusp_ref"]))  # no position loop
    # f_act is the load cell raw, f_meas its 50 Hz Butterworth low-pass from rest
    b, a = signal.butter(2, loop.scenario.actuator.filter_hz, fs=loop.scenario.control_rate_hz)
    np.testing.assert_allclose(c["f_meas"], signal.lfilter(b, a, c["f_act"]), rtol=1e-9,
                               atol=1e-9 * np.abs(c["f_act"]).max())
    assert np.abs(c["f_act"] - c["f_meas"]).max() > 0.5  # the filter does something


def test_velocities_are_the_kalman_estimate_and_lqr_acts_on_it() -> None:
    loop, rows = closed_loop("bump-lqr-actuator")
    est = design_estimator(RIG.mechanics, RIG.sensors, loop.period, Q_ROAD_DEFAULT_M2_PER_S)
    y = rows[:, [COL["zsusp"], COL["zt"], COL["acc_s"], COL["acc_u"]]]
    x_hat = np.zeros(4)
    estimates = np.empty((len(rows), 4))
    mech = mechanics_vector(RIG.mechanics)
    for k in range(len(rows)):  # u: the load cell's unfiltered force of the same tick
        x_hat = update_nonlinear(est, x_hat, float(rows[k, COL["f_act"]]), y[k], mech)
        estimates[k] = x_hat
    scale = np.abs(estimates).max(axis=0)
    assert np.all(np.abs(rows[:, COL["vs"]] - estimates[:, 1]) <= 1e-9 * scale[1])
    assert np.all(np.abs(rows[:, COL["vu"]] - estimates[:, 3]) <= 1e-9 * scale[3])
    assert np.all(np.abs(loop.estimate - estimates[-1]) <= 1e-9 * scale)
    f_cmd = -estimates @ loop.gain
    np.testing.assert_allclose(rows[:, COL["f_cmd"]], f_cmd, rtol=0,
                               atol=1e-9 * np.abs(f_cmd).max())


def test_road_setpoint_is_the_road_one_period_ahead() -> None:
    loop, rows = closed_loop("bump-lqr-actuator")
    zr = in_process("bump-lqr-actuator").column("zr")
    np.testing.assert_array_equal(rows[:, COL["zr"]], zr)  # zr(t_k) in the row
    ahead = np.array([loop.road_setpoint(k) for k in range(len(zr) - 1)])
    np.testing.assert_array_equal(ahead, zr[1:])
    # by hand: the bump (h/2)·(1 − cos(2π·v·τ/L)) from 0.5 s, at t = 0.505 s: τ·v/L = 1/3,
    # so 0.01·(1 − cos(2π/3)) = 0.015 m; tick 504 asks for t_505
    assert loop.road_setpoint(504) == pytest.approx(0.015, rel=1e-9)
    assert loop.road_setpoint(0) == 0.0


# -- stale samples, truth ----------------------------------------------------------------------


def measured(row: np.ndarray) -> np.ndarray:
    return row[[COL["f_act"], COL["zsusp"], COL["zt"], COL["acc_s"], COL["acc_u"]]]


def test_no_sample_holds_the_last_one_and_marks_the_row_stale() -> None:
    loop = MeasuredLoop(scenario(controller={"kind": "passive"}), RIG)
    first = np.array([1.5, 0.001, 0.0002, 0.3, -0.4])
    second = np.array([-2.0, -0.002, 0.0001, -0.1, 0.2])
    loop.hold(first)  # the handshake's sample
    row = loop.step_measured(None)
    np.testing.assert_array_equal(measured(row), first)
    assert row[COL["stale"]] == 1.0 and loop.stale_ticks == 1
    row = loop.step_measured(second)
    np.testing.assert_array_equal(measured(row), second)
    assert row[COL["stale"]] == 0.0 and loop.stale_ticks == 1
    for n in (2, 3):
        row = loop.step_measured(None)
        np.testing.assert_array_equal(measured(row), second)
        assert row[COL["stale"]] == 1.0 and loop.stale_ticks == n
    assert row[COL["t"]] == loop.time_of(3) == 0.003  # the clock goes on
    assert loop.tick == 4


def test_truth_columns() -> None:
    loop = MeasuredLoop(scenario(), RIG)
    row = loop.step_measured(AT_REST)
    assert len(row) == len(RIG_COLUMNS) == len(COLUMNS) + len(RIG_EXTRA_COLUMNS)
    assert math.isnan(row[COL["i_coil"]])  # a rig does not measure its current
    assert all(math.isnan(row[COL[name]]) for name in TRUTH)
    truth = (0.001, -0.02, 0.0005, 0.1, 1.5)
    row = loop.step_measured(AT_REST, truth)
    assert tuple(row[COL[name]] for name in TRUTH) == truth


# -- limits, e-stop, failure -------------------------------------------------------------------


def run_up(loop: MeasuredLoop, ticks: int = 15) -> None:
    """A few ticks at rest: the 7 V step has risen, duty 0.5, driver on."""
    for _ in range(ticks):
        loop.step_measured(AT_REST)
    assert loop.duty == pytest.approx(0.5) and loop.driver_enabled


@pytest.mark.parametrize("zsusp", [0.0376, -0.04])
def test_travel_beyond_the_limit_trips(zsusp: float) -> None:
    loop = MeasuredLoop(scenario(), RIG)
    run_up(loop)
    inside = np.array([0.0, math.copysign(0.0374, zsusp), 0.0, 0.0, 0.0])
    loop.step_measured(inside)
    assert loop.status == "running" and loop.duty == pytest.approx(0.5)
    beyond = np.array([0.0, zsusp, 0.0, 0.0, 0.0])
    row = loop.step_measured(beyond)
    assert loop.status == "tripped" and loop.done
    assert loop.duty == 0.0 and not loop.driver_enabled
    assert row[COL["duty"]] == 0.0 and row[COL["v_coil"]] == 0.0
    trip = loop.trip
    assert trip is not None
    assert trip["limit"] == "suspension_travel_limit_m" and trip["value"] == zsusp
    assert trip["bound"] == RIG.limits.suspension_travel_limit_m
    assert trip["index"] == 16 and trip["t"] == 0.016
    assert loop.events == [{"kind": "trip", **trip}]
    assert len(loop.step_measured(AT_REST)) == 0  # the run is over
    assert loop.duty == 0.0 and not loop.driver_enabled


def test_estop_zeroes_the_duty_from_the_next_step() -> None:
    loop = MeasuredLoop(scenario(), RIG)
    run_up(loop)
    assert loop.estop() == 15
    assert loop.events == [{"kind": "estop", "index": 15, "t": 15 * loop.period}]
    for _ in range(3):
        row = loop.step_measured(AT_REST)
        assert loop.duty == 0.0 and not loop.driver_enabled and row[COL["duty"]] == 0.0
        assert row[COL["v_coil"]] == 0.0
    assert loop.status == "running"  # the run goes on, passively


def test_fail_ends_the_run_with_a_watchdog_trip() -> None:
    loop = MeasuredLoop(scenario(), RIG)
    run_up(loop)
    reason = "rig watchdog: no sample from the rig for 25 ms"
    loop.fail(reason)
    assert loop.status == "failed" and loop.done and loop.failure == reason
    assert loop.duty == 0.0 and not loop.driver_enabled
    assert loop.events == [{"kind": "trip", "index": 15, "t": 0.015,
                            "limit": "rig_watchdog", "reason": reason}]
    assert len(loop.step_measured(AT_REST)) == 0


def test_finishes_after_the_last_tick() -> None:
    loop = MeasuredLoop(scenario(duration_s=0.01), RIG)
    rows = [loop.step_measured(AT_REST) for _ in range(loop.ticks)]
    assert loop.ticks == 11 and loop.status == "finished"
    assert [r[COL["t"]] for r in rows] == [k / 1000 for k in range(11)]
    assert len(loop.step_measured(AT_REST)) == 0
