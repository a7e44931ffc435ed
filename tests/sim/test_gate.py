"""The gain gate: hand-derived boundaries, agreement with the simulator, refusals, speed."""

from __future__ import annotations

import itertools
import math
import re
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from sim.closedloop import closed_loop_matrix, continuous_closed_loop_poles
from sim.errors import ParameterError
from sim.gate import (
    MAX_DELAY_TICKS,
    GateResult,
    check_gains,
    delay_margin,
    delay_ticks_of,
)
from sim.linear import design_model
from sim.lqr import WEIGHT_SETS, LqrWeights, design_lqr
from sim.params import Actuator, RigConfig, Sensors
from sim.pid import PidGains
from sim.presets import preset, presets
from sim.scenario import Scenario, scenario_from_mapping
from sim.simulator import Simulator

RIG = RigConfig()
# no noise, no mains pick-up and a 32-bit ADC: the simulated loop is linear but for the clip
QUIET = RigConfig(sensors=Sensors(load_cell_noise_N=0.0, mains_pickup_N=0.0, adc_bits=32.0,
                                  transducer_noise_m=0.0))
FLAT = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}


def scenario(controller: dict[str, Any], actuator: dict[str, Any] | None = None,
             **extra: Any) -> Scenario:
    return scenario_from_mapping({"road": FLAT, "controller": controller,
                                  "actuator": actuator or {"kind": "ideal"}, **extra})


def force_step(height_N: float) -> dict[str, Any]:
    return {"kind": "step", "height_N": height_N, "start_s": 0.01, "rise_s": 0.001}


def boundary(stable: Callable[[float], bool], lo: float, hi: float) -> float:
    """The gain where the gate's verdict changes, by bisection (stable at lo, not at hi)."""
    assert stable(lo) and not stable(hi)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def judged(make: Callable[[float], Scenario], rig: RigConfig = RIG) -> Callable[[float], bool]:
    return lambda x: check_gains(make(x), rig).stable


# -- the presets and the LQR designs --------------------------------------------------------

@pytest.mark.parametrize("name", [p["name"] for p in presets()])
def test_every_preset_is_judged_stable(name: str) -> None:
    result = check_gains(scenario_from_mapping(preset(name)), RIG)
    assert isinstance(result, GateResult)
    assert result.stable
    assert 0.0 < result.spectral_radius < 1.0
    assert result.reason.startswith(("closed loop stable at 1000 Hz", "nothing to check"))


@pytest.mark.parametrize("weights", list(WEIGHT_SETS))
def test_the_ideal_lqr_designs_pass_at_1_kHz(weights: str) -> None:
    result = check_gains(scenario({"kind": "lqr", "weights": weights}), RIG)
    assert result.stable
    assert f"margin 1 − ρ = {1.0 - result.spectral_radius:.3g}" in result.reason


def test_continuous_poles_are_those_of_the_lqr_design() -> None:
    model = design_model(RIG.mechanics)
    design = design_lqr(model, LqrWeights.named("ride-moderate"))
    poles = continuous_closed_loop_poles(model, design.K)
    np.testing.assert_allclose(poles, design.closed_loop_poles, rtol=1e-12)


def s_plane_error(rate_hz: float) -> float:
    """max |ln(z)/T − p|/|p| over the ideal LQR's discrete eigenvalues z and poles p."""
    sc = scenario({"kind": "lqr", "weights": "ride-moderate"}, control_rate_hz=rate_hz)
    T = sc.period_s
    z = np.linalg.eigvals(closed_loop_matrix(sc, RIG))
    p = continuous_closed_loop_poles(design_model(RIG.mechanics),
                                     sc.controller.gain(RIG.mechanics))
    pairs = min(itertools.permutations(range(4)),
                key=lambda order: float(np.sum(np.abs(z[list(order)] - np.exp(p * T)))))
    return float(np.max(np.abs(np.log(z[list(pairs)]) / T - p) / np.abs(p)))


def test_discrete_eigenvalues_tend_to_exp_of_the_continuous_poles_at_first_order() -> None:
    # Φ − Γ·K = e^((A−BK)T) − ½·B·K·(A − BK)·T² + O(T³): the held force lags, so each
    # eigenvalue z = e^(p_d·T) has p_d = p·(1 + O(T)); halving T halves the error.
    at_10k, at_20k = s_plane_error(1e4), s_plane_error(2e4)
    assert at_10k < 1e-3
    assert at_20k / at_10k == pytest.approx(0.5, abs=0.05)


# -- boundaries derived by hand ------------------------------------------------------------

def test_position_feedback_on_the_ideal_actuator_is_unstable_past_the_spring() -> None:
    # Fa = −k·zsusp is a spring of stiffness −k across the suspension; static instability
    # (a real eigenvalue z = e^(0·T) = 1, whatever T) when ks − k < 0: k = ks exactly.
    ks = RIG.mechanics.suspension_stiffness_N_per_m
    k = boundary(judged(lambda x: scenario({"kind": "lqr", "K": [x, 0.0, 0.0, 0.0]})),
                 0.0, 5000.0)
    assert k == pytest.approx(ks, rel=1e-6)


def test_a_destabilising_lqr_gain_is_refused_with_its_name_and_bound() -> None:
    sc = scenario({"kind": "lqr", "weights": "ride-moderate"})
    result = check_gains(sc, RIG, lqr_K=[5000.0, 0.0, 0.0, 0.0])
    assert not result.stable
    assert result.spectral_radius > 1.0
    assert "K[0] (zsusp) = 5000 N/m is too high" in result.reason
    assert "stable up to about 1157 N/m" in result.reason  # ks = 1157.25 N/m
    assert "continuous-time loop is unstable too" in result.reason


def test_skyhook_is_unstable_past_twice_the_mass_over_the_period() -> None:
    # ms·Δżs = −c·żs·T per tick: z = 1 − c·T/ms reaches −1 at c = 2·ms/T (the springs move it
    # a little); the continuous loop is stable for every c, the rate is too low.
    ms = RIG.mechanics.sprung_mass_kg
    c = boundary(judged(lambda x: scenario({"kind": "skyhook", "c_sky_Nspm": x})), 0.0, 1e5)
    assert c == pytest.approx(2.0 * ms / 1e-3, rel=5e-3)
    result = check_gains(scenario({"kind": "skyhook", "c_sky_Nspm": 100.0}), RIG,
                         skyhook_c_sky_Nspm=1.1 * c)
    assert not result.stable
    assert "the skyhook's c_sky = " in result.reason
    assert "1000 Hz is too slow for these gains" in result.reason
    assert "oscillation at 500 Hz" in result.reason


def test_the_force_loop_boundary_of_a_coil_without_back_emf() -> None:
    # With Ke = 0 the current obeys i' = a·i + (1 − a)·v/R (a = e^(−R·T/L)) and the
    # proportional loop v = −kp·Kf·i: z = a − (1 − a)·kp·Kf/R = −1 at kp = (1 + a)·R/((1 − a)·Kf).
    act = Actuator(back_emf_V_s_per_m=0.0)
    a = math.exp(-act.coil_resistance_ohm * 1e-3 / act.coil_inductance_H)
    expected = (1 + a) * act.coil_resistance_ohm / ((1 - a) * act.force_constant_N_per_A)

    def make(kp: float) -> Scenario:
        return scenario({"kind": "force_pid", "reference": force_step(1.0)},
                        {"kind": "voice_coil", "force_pid": {"kp": kp, "ki": 0.0, "kd": 0.0}})

    kp = boundary(judged(make, RigConfig(actuator=act)), 0.0, 5.0)
    assert kp == pytest.approx(expected, rel=1e-9)


# -- the gate agrees with the simulator ------------------------------------------------------

def coil(kp: float, ki: float = 40.0, kd: float = 0.0, filter_hz: float | None = None,
         corner_hz: float = 100.0) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": "voice_coil", "force_pid": {
        "kp": kp, "ki": ki, "kd": kd, "derivative_filter_hz": corner_hz}}
    if filter_hz is not None:
        out["filter_hz"] = filter_hz
    return out


# name: (scenario of the gain x, initial state, column watched, bracket, relative step)
AGREEMENT: dict[str, tuple[Callable[[float], Scenario], list[float] | None, str,
                           tuple[float, float], float]] = {
    "force loop kp, unfiltered": (
        lambda x: scenario({"kind": "force_pid", "reference": force_step(0.01)}, coil(x),
                           plant="linear", duration_s=1.0),
        None, "f_act", (0.1, 3.0), 0.005),
    "force loop kp, 50 Hz filter": (
        lambda x: scenario({"kind": "force_pid", "reference": force_step(0.1)},
                           coil(x, filter_hz=50.0), plant="linear", duration_s=1.0),
        None, "f_act", (0.1, 3.0), 0.02),
    "force loop kd, 200 Hz corner": (
        lambda x: scenario({"kind": "force_pid", "reference": force_step(0.1)},
                           coil(0.4, kd=x, filter_hz=50.0, corner_hz=200.0), plant="linear",
                           duration_s=1.0),
        None, "f_act", (0.0, 0.1), 0.02),
    "force loop kp under the LQR": (
        lambda x: scenario({"kind": "lqr", "weights": "ride-moderate"}, coil(x, filter_hz=50.0),
                           plant="linear", duration_s=1.0),
        [1e-3, 0.0, 0.0, 0.0], "f_act", (0.1, 3.0), 0.02),
    "position loop kp": (
        lambda x: scenario({"kind": "position_pid", "gains": {"kp": x, "ki": 3000.0, "kd": 20.0},
                            "reference": {"kind": "step", "height_m": 1e-5, "start_s": 0.01,
                                          "rise_s": 0.001}},
                           {"kind": "voice_coil"}, plant="linear", duration_s=1.0),
        None, "zsusp", (600.0, 1e5), 0.05),
    "skyhook on the ideal actuator": (
        lambda x: scenario({"kind": "skyhook", "c_sky_Nspm": x}, plant="linear",
                           duration_s=0.5),
        [0.0, 1e-7, 0.0, 0.0], "vs", (100.0, 1e5), 0.01),
}


def envelope(sc: Scenario, x0: list[float] | None, column: str) -> tuple[np.ndarray, int]:
    """RMS over 20-tick windows of the tick-to-tick change of ``column`` (it isolates the
    fast critical mode from the slow mechanics), from tick 100 until the coil voltage or the
    force gets near saturation or a limit; and the ticks used."""
    sim = Simulator(sc, QUIET)
    if x0 is not None:
        sim.set_initial_state(x0)
    trace = sim.run()
    near_clip = (np.abs(trace.column("v_coil")) > 5.0) | (np.abs(trace.column("f_act")) > 100.0)
    end = int(np.argmax(near_clip)) if near_clip.any() else len(near_clip)
    change = np.diff(trace.column(column)[:end])[100:]
    windows = change[: len(change) // 20 * 20].reshape(-1, 20)
    return np.sqrt(np.mean(windows**2, axis=1)), end


@pytest.mark.parametrize("case", list(AGREEMENT))
def test_the_gate_agrees_with_the_simulated_linear_loop(case: str) -> None:
    make, x0, column, (lo, hi), step = AGREEMENT[case]
    edge = boundary(judged(make, QUIET), lo, hi)
    # just below the boundary the fast mode dies out
    env, _ = envelope(make(edge * (1 - step)), x0, column)
    assert check_gains(make(edge * (1 - step)), QUIET).stable
    assert env[-1] < 0.7 * env[0]
    # just above it grows, at the rate of the gate's eigenvalue, before anything saturates
    unstable = check_gains(make(edge * (1 + step)), QUIET)
    assert not unstable.stable
    env, used = envelope(make(edge * (1 + step)), x0, column)
    assert used > 300
    assert env[-1] > 1.5 * env[0]
    rate = np.polyfit(20.0 * np.arange(len(env)), np.log(env), 1)[0]
    assert rate == pytest.approx(math.log(unstable.spectral_radius), rel=0.05)


# -- refusals and their reasons ------------------------------------------------------------

def test_a_too_high_force_kp_is_refused_naming_the_loop_and_the_gain() -> None:
    sc = scenario_from_mapping(preset("bump-lqr-actuator"))
    result = check_gains(sc, RIG, force_pid=PidGains(5.0, 40.0, 0.0))
    assert not result.stable
    assert result.reason.startswith("closed loop unstable at 1000 Hz: spectral radius 1.")
    assert "the force loop's kp = 5 V/N is too high (stable up to about 1.701 V/N" in result.reason
    assert "saturation, noise and quantisation ignored" in result.reason


@pytest.mark.parametrize(("name", "field"), [("bump-lqr-actuator", "force_pid"),
                                              ("position-step", "position_pid")])
def test_a_huge_derivative_gain_with_a_fast_corner_is_refused(name: str, field: str) -> None:
    sc = scenario_from_mapping(preset(name))
    force = field == "force_pid"
    kd = 1.0 if force else 1e3
    gains = PidGains(0.4 if force else 600.0, 40.0 if force else 3000.0, kd, 1e4)
    given: dict[str, Any] = {field: gains}
    result = check_gains(sc, RIG, **given)
    assert not result.stable
    loop = field.removesuffix("_pid")
    assert f"the {loop} loop's kd = {kd:g} V·s/" in result.reason
    assert "derivative corner 10000 Hz" in result.reason
    # the bound the reason names is the boundary
    found = re.search(r"kd = \S+ V·s/. is too high \(stable up to about (\S+) V·s/", result.reason)
    assert found is not None
    bound = float(found.group(1))
    near = []
    for f in (0.999, 1.001):
        given = {field: replace(gains, kd=bound * f)}
        near.append(check_gains(sc, RIG, **given).stable)
    assert near == [True, False]


def test_several_gains_together_are_blamed_when_no_single_one_is() -> None:
    sc = scenario({"kind": "lqr", "weights": "ride-moderate"}, coil(0.4, filter_hz=50.0))
    result = check_gains(sc, RIG, lqr_K=[5e4, 1e4, -1e4, 100.0])
    assert not result.stable
    assert "no single gain is to blame" in result.reason


# -- what is given, what is kept -----------------------------------------------------------

def test_gains_not_given_keep_the_scenario_values() -> None:
    sc = scenario_from_mapping(preset("bump-lqr-actuator"))
    same = check_gains(sc, RIG, force_pid=sc.actuator.force_pid,
                       lqr_K=list(sc.controller.gain(RIG.mechanics)))
    assert same == check_gains(sc, RIG)
    other = check_gains(sc, RIG, force_pid=PidGains(1.0, 40.0, 0.0))
    assert other.spectral_radius != same.spectral_radius


def test_passive_tests_report_the_open_loop_spectral_radius() -> None:
    # no feedback: ρ = e^(T·max Re λ(A)) of the passive rig
    result = check_gains(scenario({"kind": "passive"}), RIG)
    slowest = float(np.max(np.linalg.eigvals(design_model(RIG.mechanics).A).real))
    assert result.stable
    assert result.spectral_radius == pytest.approx(math.exp(slowest * 1e-3), rel=1e-12)
    assert result.reason.startswith("nothing to check")


@pytest.mark.parametrize(("sc", "given", "field"), [
    (scenario({"kind": "lqr", "weights": "ride-moderate"}),
     {"force_pid": PidGains(0.4, 40.0, 0.0)}, "force_pid"),
    (scenario({"kind": "skyhook", "c_sky_Nspm": 120.0}), {"lqr_K": [1.0, 2.0, 3.0, 4.0]},
     "lqr"),
    (scenario({"kind": "lqr", "weights": "ride-moderate"}), {"skyhook_c_sky_Nspm": 100.0},
     "skyhook"),
    (scenario({"kind": "force_pid", "reference": force_step(1.0)}, coil(0.4)),
     {"position_pid": PidGains(600.0, 3000.0, 20.0)}, "position_pid"),
    (scenario({"kind": "passive"}, coil(0.4)), {"force_pid": PidGains(0.4, 40.0, 0.0)},
     "force_pid"),
])
def test_a_gain_kind_the_test_does_not_have_is_refused(sc: Scenario, given: dict[str, Any],
                                                       field: str) -> None:
    with pytest.raises(ParameterError) as caught:
        check_gains(sc, RIG, **given)
    assert caught.value.field == field


LQR_COIL = scenario({"kind": "lqr", "weights": "ride-moderate"}, coil(0.4))


@pytest.mark.parametrize(("sc", "given", "field"), [
    (LQR_COIL, {"force_pid": {"kp": 0.4}}, "force_pid"),
    (LQR_COIL, {"lqr_K": [1.0, 2.0, math.inf, 4.0]}, "lqr.K[2]"),
    (LQR_COIL, {"lqr_K": [1.0, 2.0, 3.0]}, "lqr.K"),
    (LQR_COIL, {"lqr_K": [1.0, 2.0, 3.0, 2e7]}, "lqr.K[3]"),
    (scenario({"kind": "skyhook", "c_sky_Nspm": 120.0}), {"skyhook_c_sky_Nspm": -1.0},
     "skyhook.c_sky_Nspm"),
    (scenario({"kind": "skyhook", "c_sky_Nspm": 120.0}), {"skyhook_c_sky_Nspm": 1e6},
     "skyhook.c_sky_Nspm"),
])
def test_gains_out_of_bounds_are_refused(sc: Scenario, given: dict[str, Any],
                                         field: str) -> None:
    with pytest.raises(ParameterError) as caught:
        check_gains(sc, RIG, **given)
    assert caught.value.field == field


# -- speed ---------------------------------------------------------------------------------

@pytest.mark.parametrize("gains", [None, PidGains(5.0, 40.0, 0.0)], ids=["stable", "refused"])
def test_check_gains_is_fast(gains: PidGains | None) -> None:
    # the server calls it inside a PATCH: the budget is 20 ms; 100 ms allows a loaded machine
    sc = scenario_from_mapping(preset("bump-lqr-actuator"))
    check_gains(sc, RIG, force_pid=gains)
    times = []
    for _ in range(20):
        start = time.perf_counter()
        check_gains(sc, RIG, force_pid=gains)
        times.append(time.perf_counter() - start)
    assert float(np.median(times)) < 0.1


def test_pid_gains_outside_their_bounds_cannot_even_be_built() -> None:
    with pytest.raises(ParameterError, match=r"^kp: must be >= 0"):
        PidGains(-1.0, 40.0, 0.0)
    with pytest.raises(ParameterError, match=r"^ki: must be finite"):
        PidGains(0.4, math.nan, 0.0)
    with pytest.raises(ParameterError, match=r"^kd: must be >= 0 and <= 1e\+06"):
        PidGains(0.4, 40.0, 2e6)
    with pytest.raises(ParameterError, match=r"^derivative_filter_hz: must be > 0"):
        PidGains(0.4, 40.0, 0.0, 0.0)


# -- a network rig: the actuator one period late ------------------------------------------------


def test_one_period_of_delay_is_one_more_state_holding_the_input() -> None:
    scenario = scenario_from_mapping(preset("bump-lqr"))  # ideal actuator: M = Φ − Γ·K
    K = scenario.controller.gain(RIG.mechanics)
    now = closed_loop_matrix(scenario, RIG)
    late = closed_loop_matrix(scenario, RIG, delay_ticks=1)
    assert late.shape == (5, 5)
    Gamma = late[0:4, 4]
    Phi = now + np.outer(Gamma, K)  # undo −Γ·K: the plant alone
    np.testing.assert_allclose(late[0:4, 0:4], Phi, atol=1e-15)
    np.testing.assert_allclose(late[4, 0:4], -K)  # the next input is −K·x_k
    assert late[4, 4] == 0.0
    # with no feedback the delay adds only the held input's eigenvalue 0
    passive = closed_loop_matrix(scenario, RIG, lqr_K=[0.0, 0.0, 0.0, 0.0], delay_ticks=1)
    eig = np.sort_complex(np.linalg.eigvals(passive))
    expected = np.sort_complex(np.append(np.linalg.eigvals(Phi), 0.0))
    np.testing.assert_allclose(eig, expected, atol=1e-12)
    with pytest.raises(ParameterError, match="delay_ticks"):
        check_gains(scenario, RIG, delay_ticks=MAX_DELAY_TICKS + 1)
    with pytest.raises(ParameterError, match="delay_ticks"):
        check_gains(scenario, RIG, delay_ticks=-1)


def test_d_periods_of_delay_are_d_states_shifting_the_input() -> None:
    scenario = scenario_from_mapping(preset("bump-lqr"))
    K = scenario.controller.gain(RIG.mechanics)
    late = closed_loop_matrix(scenario, RIG, delay_ticks=3)
    assert late.shape == (7, 7)
    np.testing.assert_allclose(late[4, 0:4], -K)  # w_1 ← −K·x_k
    assert late[5, 4] == 1.0 and late[6, 5] == 1.0  # w_2 ← w_1, w_3 ← w_2
    assert np.all(late[0:4, 4:6] == 0.0)  # the plant sees only the oldest input, w_3
    np.testing.assert_allclose(late[0:4, 6], closed_loop_matrix(scenario, RIG,
                                                                delay_ticks=1)[0:4, 4])
    # no feedback: the plant's eigenvalues and d zeros
    passive = closed_loop_matrix(scenario, RIG, lqr_K=[0.0, 0.0, 0.0, 0.0], delay_ticks=3)
    eig = np.sort_complex(np.linalg.eigvals(passive))
    Phi = late[0:4, 0:4]
    expected = np.sort_complex(np.append(np.linalg.eigvals(Phi), [0.0, 0.0, 0.0]))
    np.testing.assert_allclose(eig, expected, atol=1e-5)  # a triple 0 is found to ~ε^(1/3)


def _delayed_run(scenario: Scenario, d: int, ticks: int) -> float:
    """|x| after `ticks` of x_(k+1) = Φ·x_k − Γ·K·x_(k−d) from x_0 = e_0, iterated directly
    (an input buffer, not the gate's matrix), relative to |x_0|."""
    M = closed_loop_matrix(scenario, RIG, delay_ticks=1)
    Phi, Gamma = M[0:4, 0:4], M[0:4, 4]
    K = scenario.controller.gain(RIG.mechanics)
    x = np.array([1e-3, 0.0, 0.0, 0.0])
    inputs = [0.0] * d
    for _ in range(ticks):
        inputs.append(float(-K @ x))
        x = Phi @ x + Gamma * inputs.pop(0)
    return float(np.linalg.norm(x) / 1e-3)


def test_the_delay_margin_is_where_a_directly_iterated_loop_starts_to_grow() -> None:
    """Ideal LQR at 200 Hz (few periods of margin): stable (decaying) at the margin, growing
    one period beyond it, in a loop iterated with an input buffer."""
    s = scenario_from_mapping({**preset("bump-lqr"), "control_rate_hz": 200.0})
    margin = delay_margin(s, RIG, max_ticks=MAX_DELAY_TICKS)
    assert 1 <= margin < 30, margin
    assert check_gains(s, RIG, delay_ticks=margin).stable
    assert not check_gains(s, RIG, delay_ticks=margin + 1).stable
    assert _delayed_run(s, margin, 20000) < 1e-6
    assert _delayed_run(s, margin + 1, 20000) > 100.0  # ρ = 1.0002: e^4.4 in 20000 ticks
    assert delay_margin(s, RIG, max_ticks=1) == 1  # capped
    with pytest.raises(ParameterError, match="max_ticks"):
        delay_margin(s, RIG, max_ticks=0)


def test_the_thesis_gains_delay_margins_on_a_network_rig() -> None:
    """The preset LQR through the coil stays stable up to 6 periods of delay at 1 kHz (round
    trips under 6 ms); a test without feedback gains has no delay limit."""
    coil = scenario_from_mapping(preset("bump-lqr-actuator"))
    assert delay_margin(coil, RIG, max_ticks=50) == 6
    assert not check_gains(coil, RIG, delay_ticks=7).stable
    assert "7 periods late" in check_gains(coil, RIG, delay_ticks=7).reason
    # a softer force loop tolerates more delay; a live change is judged with its own gains
    assert delay_margin(coil, RIG, max_ticks=50, force_pid=PidGains(0.2, 10.0, 0.0)) > 6
    passive = scenario_from_mapping(preset("open-loop-5hz"))
    assert delay_margin(passive, RIG, max_ticks=17) is None


@pytest.mark.parametrize(("rtt_s", "period_s", "ticks"), [
    (0.0, 1e-3, 1), (0.3e-3, 1e-3, 1), (0.999e-3, 1e-3, 1), (1.0e-3, 1e-3, 2),
    (32e-3, 1e-3, 33), (31.5e-3, 1e-3, 32), (4.9e-3, 5e-3, 1), (12e-3, 5e-3, 3)])
def test_delay_ticks_of_a_round_trip(rtt_s: float, period_s: float, ticks: int) -> None:
    assert delay_ticks_of(rtt_s, period_s) == ticks


def test_delay_ticks_of_refuses_bad_input() -> None:
    with pytest.raises(ParameterError, match="round_trip_s"):
        delay_ticks_of(-1e-3, 1e-3)
    with pytest.raises(ParameterError, match="period_s"):
        delay_ticks_of(1e-3, 0.0)


def test_the_delay_lowers_the_force_loops_limit_and_the_reason_says_so() -> None:
    scenario = scenario_from_mapping(preset("bump-lqr-actuator"))
    gains = PidGains(1.2, 40.0, 0.0)
    assert check_gains(scenario, RIG, force_pid=gains).stable  # limit about 1.70 V/N
    late = check_gains(scenario, RIG, force_pid=gains, delay_ticks=1)
    assert not late.stable
    found = re.search(r"stable up to about ([0-9.]+) V/N", late.reason)
    assert found is not None, late.reason
    limit = float(found.group(1))
    assert 0.8 < limit < 1.1, late.reason  # measured 0.9357 V/N
    assert "one period late" in late.reason
    # every thesis preset with the coil stays stable on a network rig
    for p in presets():
        s = scenario_from_mapping(p["scenario"])
        if s.actuator.coil:
            assert check_gains(s, RIG, delay_ticks=1).stable, p["name"]
