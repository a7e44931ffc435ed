"""Calibration, counts ↔ SI: one count of each channel by hand, mid-travel, the round trip of
every code, clipping, and that the simulator's measured channels are whole counts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.calibration import ACC_S, ACC_U, FORCE, RIG_CHANNELS, ZSUSP, ZT, Calibration
from sim.params import RigConfig, Sensors
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import simulate

CAL = Calibration.of(Sensors())
LSB_V = 20.0 / 65536  # ±10 V over 16 bits
MID_TRAVEL = 16384  # 5 V: half of the transducer's 0…10 V, in counts of the ±10 V ADC


def test_channels_in_protocol_order() -> None:
    assert RIG_CHANNELS == ("force", "zsusp", "zt", "acc_s", "acc_u")
    assert (FORCE, ZSUSP, ZT, ACC_S, ACC_U) == (0, 1, 2, 3, 4)


def test_one_count_of_each_channel_by_hand() -> None:
    # docs/rig-protocol.md "Calibration": 3 mV/V · 10 V / 1112 N · (1 + 49.4 kΩ/499 Ω)
    volts_per_newton = 3e-3 * 10.0 / 1112.0 * (1.0 + 49400.0 / 499.0)
    assert CAL.scale[FORCE] == pytest.approx(LSB_V / volts_per_newton, rel=1e-12)
    assert CAL.scale[ZSUSP] == CAL.scale[ZT] == pytest.approx(LSB_V * 0.075 / 10.0, rel=1e-12)
    assert CAL.scale[ACC_S] == CAL.scale[ACC_U] == pytest.approx(LSB_V / 0.2039, rel=1e-12)
    # the rounded figures the docs print
    assert f"{CAL.scale[FORCE]:.4g}" == "0.1131"  # N
    assert f"{CAL.scale[ZSUSP] * 1e6:.4g}" == "2.289"  # µm
    assert f"{CAL.scale[ACC_S] * 1e3:.4g}" == "1.497"  # mm/s²
    counts = np.array([1234, 0, 0, 0, 0])
    assert CAL.to_si(counts)[FORCE] == pytest.approx(139.6, abs=0.05)  # "1234 counts ≈ 139.6 N"


def test_mid_travel_is_zero_deflection_and_zero_counts_are_zero_force() -> None:
    si = CAL.to_si(np.array([0, MID_TRAVEL, MID_TRAVEL, 0, 0]))
    np.testing.assert_array_equal(si, np.zeros(5))
    np.testing.assert_array_equal(CAL.to_counts(np.zeros(5)), [0, MID_TRAVEL, MID_TRAVEL, 0, 0])
    # the transducer's ends: 0 V is −37.5 mm; +37.5 mm would be 10 V = 32768, one past the
    # ADC's top code, so the highest reading is 32767 counts
    assert CAL.to_si(np.array([0, 0, 0, 0, 0]))[ZSUSP] == pytest.approx(-0.0375, rel=1e-12)
    assert CAL.to_counts(np.array([0.0, 0.0375, -0.0375, 0.0, 0.0]))[ZSUSP:ZT + 1].tolist() == [
        32767, 0]


def test_count_range() -> None:
    assert CAL.count_range == (-32768, 32767)
    assert Calibration.of(Sensors(adc_bits=12.0)).count_range == (-2048, 2047)
    assert CAL.adc_bits == 16 and CAL.adc_range_V == 10.0


def test_every_code_round_trips() -> None:
    lo, hi = CAL.count_range
    codes = np.repeat(np.arange(lo, hi + 1, dtype=np.int64)[:, None], 5, axis=1)
    back = CAL.to_counts(CAL.to_si(codes))
    assert back.dtype == np.int64
    np.testing.assert_array_equal(back, codes)


sensors = st.builds(
    Sensors,
    adc_bits=st.integers(8, 24).map(float),
    adc_range_V=st.floats(1.0, 20.0),
    load_cell_capacity_N=st.floats(100.0, 1e4),
    amplifier_gain_resistor_ohm=st.floats(50.0, 1e5),
    transducer_range_m=st.floats(0.01, 1.0),
    transducer_excitation_V=st.floats(1.0, 20.0),
    accelerometer_sensitivity_V_per_m_per_s2=st.floats(0.001, 1.0),
)


@settings(max_examples=100, deadline=None)
@given(s=sensors, fractions=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
def test_round_trip_for_any_sensor_chain(s: Sensors, fractions: list[float]) -> None:
    cal = Calibration.of(s)
    lo, hi = cal.count_range
    codes = np.array([lo + round(f * (hi - lo)) for f in fractions], dtype=np.int64)
    np.testing.assert_array_equal(cal.to_counts(cal.to_si(codes)), codes)
    # a value a third of a count away rounds back to the same code
    nudged = cal.to_si(codes) + np.array(cal.scale) / 3.0 * np.array([1, -1, 1, -1, 1])
    np.testing.assert_array_equal(cal.to_counts(nudged), codes)


def test_to_counts_rounds_to_the_nearest_code() -> None:
    scale = np.array(CAL.scale)
    base = np.array([10, 20000, 123, -40, 7])
    si = CAL.to_si(base)
    np.testing.assert_array_equal(CAL.to_counts(si + 0.49 * scale), base)
    np.testing.assert_array_equal(CAL.to_counts(si + 0.51 * scale), base + 1)
    np.testing.assert_array_equal(CAL.to_counts(si - 0.51 * scale), base - 1)


def test_clips_at_the_code_range() -> None:
    lo, hi = CAL.count_range
    high = CAL.to_counts(np.array([1e6, 1.0, 1.0, 1e3, 1e9]))
    low = CAL.to_counts(np.array([-1e6, -1.0, -1.0, -1e3, -1e9]))
    np.testing.assert_array_equal(high, [hi] * 5)
    np.testing.assert_array_equal(low, [lo] * 5)
    # the full scale of the load cell channel: ±10 V / 2.698 mV/N ≈ ±3707 N (docs/physics.md)
    assert CAL.to_si(np.array([hi, 0, 0, 0, 0]))[FORCE] == pytest.approx(3707, abs=1)


MEASURED = {"force": "f_meas", "zsusp": "zsusp_meas", "zt": "zt_meas", "acc_s": "acc_s_meas",
            "acc_u": "acc_u_meas"}


@pytest.mark.parametrize("name", ["open-loop-5hz", "bump-lqr-actuator", "bump-passive"])
def test_simulated_measurements_are_whole_counts(name: str) -> None:
    rig = RigConfig()
    scenario = scenario_from_mapping(preset(name))
    trace, _ = simulate(scenario, rig)
    # f_meas is the load cell after its low-pass when the test has one: not a count multiple
    channels = [c for c in RIG_CHANNELS if c != "force" or scenario.actuator.filter_hz is None]
    assert ("force" in channels) == (name != "bump-lqr-actuator")
    cal = Calibration.of(rig.sensors)
    for c in channels:
        i = RIG_CHANNELS.index(c)
        v = trace.column(MEASURED[c])
        assert np.ptp(v) > 10 * cal.scale[i], c  # the channel does move
        values = np.zeros((len(v), 5))
        values[:, i] = v
        back = cal.to_si(cal.to_counts(values))[:, i]
        # rtol 1e-12 of the value; near mid-travel a displacement is the difference of two
        # numbers of ~range/2, so the absolute part is 1e-12 of that
        atol = 1e-12 * max(abs(cal.offset[i]), cal.scale[i])
        np.testing.assert_allclose(back, v, rtol=1e-12, atol=atol, err_msg=c)
