"""The PID loop: each term by hand, anti-windup, derivative on measurement, bumpless changes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim.errors import ParameterError
from sim.pid import (
    DERIV,
    INTEGRAL,
    LAST_E,
    N_PID_STATE,
    PidGains,
    change_gains,
    gains_vector,
    pid_update,
)

T = 1e-3


def loop(gains: PidGains, sign: float = 1.0, limit: float = 14.0) -> tuple[np.ndarray, np.ndarray]:
    return gains_vector(gains, T, sign, limit), np.zeros(N_PID_STATE)


def test_proportional_term_is_kp_times_error() -> None:
    g, s = loop(PidGains(kp=0.4, ki=0.0, kd=0.0))
    assert pid_update(10.0, 4.0, T, g, s) == pytest.approx(0.4 * 6.0)


def test_integral_accumulates_ki_T_e_per_tick() -> None:
    g, s = loop(PidGains(kp=0.0, ki=40.0, kd=0.0))
    outputs = [pid_update(1.0, 0.0, T, g, s) for _ in range(5)]
    # u_k = I_k, and I grows by ki·T·e = 0.04 after each tick
    assert outputs == pytest.approx([0.0, 0.04, 0.08, 0.12, 0.16])


def test_derivative_acts_on_the_measurement_not_on_a_reference_step() -> None:
    g, s = loop(PidGains(kp=0.0, ki=0.0, kd=1.0, derivative_filter_hz=1e5))
    pid_update(0.0, 0.0, T, g, s)
    assert pid_update(5.0, 0.0, T, g, s) == 0.0  # reference jumps: no kick
    u = pid_update(5.0, 1e-3, T, g, s)  # measurement rises 1 mm in one tick
    alpha = g[3]
    assert u == pytest.approx(-(1.0 - alpha) * 1e-3 / T)


def test_output_is_clipped_and_the_integral_does_not_wind_up() -> None:
    g, s = loop(PidGains(kp=1.0, ki=1000.0, kd=0.0), limit=2.0)
    for _ in range(1000):
        u = pid_update(100.0, 0.0, T, g, s)
    assert u == 2.0
    # unclipped the integral would be ~1e5; with conditional integration it stays put
    assert s[INTEGRAL] < 1.0


def test_sign_inverts_the_output_for_the_position_loop() -> None:
    g, s = loop(PidGains(kp=100.0, ki=0.0, kd=0.0), sign=-1.0)
    assert pid_update(0.01, 0.0, T, g, s) == pytest.approx(-1.0)


@given(
    st.floats(0, 10), st.floats(0, 100), st.floats(0, 0.1),
    st.floats(0, 10), st.floats(0, 100), st.floats(0, 0.1),
    st.floats(-5, 5), st.floats(-5, 5),
)
def test_gain_change_is_bumpless(
    kp0: float, ki0: float, kd0: float, kp1: float, ki1: float, kd1: float,
    ref: float, meas: float,
) -> None:
    """At the instant of a change, P + I + D with the new gains equals the old output."""
    g, s = loop(PidGains(kp0, ki0, kd0), limit=1e9)
    for i in range(20):
        pid_update(ref, meas + 0.01 * i, T, g, s)
    e = s[LAST_E]
    before = g[0] * e + s[INTEGRAL] + g[2] * s[DERIV]
    change_gains(g, s, PidGains(kp1, ki1, kd1), T)
    after = g[0] * e + s[INTEGRAL] + g[2] * s[DERIV]
    assert after == pytest.approx(before, abs=1e-9 * (1 + abs(before)))


def test_gains_are_validated_with_the_field_name() -> None:
    with pytest.raises(ParameterError, match=r"actuator\.force_pid\.kp: must be >= 0"):
        PidGains.from_mapping({"kp": -1.0}, "actuator.force_pid")
    with pytest.raises(ParameterError, match=r"actuator\.force_pid\.ki: must be a number"):
        PidGains.from_mapping({"ki": "fast"}, "actuator.force_pid")
    with pytest.raises(ParameterError, match=r"actuator\.force_pid\.kq: is not a known field"):
        PidGains.from_mapping({"kq": 1.0}, "actuator.force_pid")
