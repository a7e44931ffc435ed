"""The virtual rig: rest, Ohm's law and the spring at steady state, the coil's L/R rise, the
open driver, the road, energy, reproducible noise, refusals, and the same numbers as the
simulator under the same voltage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.calibration import ACC_S, ACC_U, FORCE, ZSUSP, ZT
from sim.params import RigConfig
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import simulate
from sim.virtualrig import VirtualRig

RIG = RigConfig()
MECH = RIG.mechanics
R_OHM = RIG.actuator.coil_resistance_ohm  # 4 Ω
KF = RIG.actuator.force_constant_N_per_A  # 10 N/A
KS = MECH.suspension_stiffness_N_per_m  # 1157.25 N/m
MID_TRAVEL = 16384  # counts of 0 m on the 0…10 V transducer through the ±10 V ADC
# The passive rig creeps to rest with τ ≈ 0.5 s (the damper's Coulomb term has a slope of
# 550 N·s/m at v = 0 against ks); 6 s leave e^(−12) ≈ 6e-6 of a displacement.
SETTLE_S = 6.0


def energy(rig: VirtualRig) -> float:
    """½·ms·żs² + ½·mu·żu² + ½·ks·zsusp² + ½·kt·zt² [J], deviations from equilibrium (the
    static terms cancel, docs/physics.md section 3; two-sided tire, flat road)."""
    zsusp, vs, zt, vu, _ = rig.truth()
    return 0.5 * (MECH.sprung_mass_kg * vs**2 + MECH.unsprung_mass_kg * vu**2
                  + KS * zsusp**2 + MECH.tire_stiffness_N_per_m * zt**2)


def test_at_rest_it_reads_mid_travel_and_no_force() -> None:
    rig = VirtualRig(RIG, seed=5)
    counts = []
    for k in range(1000):
        rig.advance(1e-3, None)
        counts.append(rig.read(k * 1e-3))
    assert rig.truth() == (0.0, 0.0, 0.0, 0.0, 0.0)  # rest stays rest, exactly
    c = np.array(counts)
    assert c.dtype == np.int64
    mean, std = c.mean(axis=0), c.std(axis=0)
    # 1000 samples: the mean is within ~0.3 counts of the truth (1 σ); the bounds are ~6 σ
    assert abs(mean[ZSUSP] - MID_TRAVEL) < 2.0 and abs(mean[ZT] - MID_TRAVEL) < 2.0
    assert abs(mean[FORCE]) < 2.0
    assert abs(mean[ACC_S]) < 3.0 and abs(mean[ACC_U]) < 3.0
    # the noise: 20 µm / 2.289 µm = 8.74 counts RMS (measured 8.85, 8.56)
    count_m = RIG.sensors.adc_lsb_V * 0.075 / 10.0
    assert std[ZSUSP] == pytest.approx(2e-5 / count_m, rel=0.1)
    # force: 0.2 N of noise and 1.5 N of 60 Hz pick-up: √(0.2² + 1.5²/2) = 1.08 N RMS
    assert std[FORCE] * rig.calibration.scale[FORCE] == pytest.approx(1.08, rel=0.1)


@pytest.mark.parametrize("voltage", [2.0, -3.0])
def test_constant_voltage_steady_state_is_ohm_and_the_spring(voltage: float) -> None:
    rig = VirtualRig(RIG, seed=1)
    rig.drive(voltage, True)
    rig.advance(SETTLE_S, None)
    zsusp, vs, zt, vu, i = rig.truth()
    current = voltage / R_OHM  # still: no back-EMF
    assert i == pytest.approx(current, rel=1e-4)
    # Fa = Kf·i > 0 pushes the masses apart: the spring carries it, zsusp = −Fa/ks
    # (2 V: −4.3206 mm); the tire carries nothing extra (ms·z̈s + mu·z̈u = kt·zt = 0)
    assert zsusp == pytest.approx(-KF * current / KS, rel=1e-3)
    assert abs(zt) < 1e-3 * abs(zsusp)
    assert abs(vs) < 1e-4 and abs(vu) < 1e-4
    # the load cell reads Kf·i (t = 0: no mains pick-up; 400 readings average the noise)
    force = np.mean([rig.measure(0.0)[FORCE] for _ in range(400)])
    assert force == pytest.approx(KF * current, abs=0.05)
    # the transducer reads the deflection
    assert np.mean([rig.measure(0.0)[ZSUSP] for _ in range(400)]) == pytest.approx(
        zsusp, abs=5e-6)


def test_current_rises_with_the_coil_time_constant() -> None:
    rig = VirtualRig(RIG)
    rig.drive(2.0, True)
    tau = RIG.actuator.coil_inductance_H / R_OHM  # 0.75 ms
    rig.advance(tau, None)
    # i(τ) = V/R·(1 − e^(−1)) = 0.3161 A; the back-EMF of the motion that has begun
    # takes 0.17 % (measured 0.3155 A)
    assert rig.truth()[4] == pytest.approx(2.0 / R_OHM * (1 - math.exp(-1)), rel=0.01)


def test_disabled_driver_zeroes_the_current_at_once() -> None:
    rig = VirtualRig(RIG)
    rig.drive(10.0, True)
    rig.advance(0.01, None)
    assert rig.truth()[4] > 2.0
    rig.drive(10.0, False)  # a voltage with the driver open is no voltage
    assert rig.truth()[4] == 0.0
    rig.advance(0.05, None)
    assert rig.truth()[4] == 0.0
    assert rig.measure(0.0)[FORCE] == pytest.approx(0.0, abs=1.0)  # noise only (≤ 3.7 σ)


def test_road_step_held_long_lifts_both_masses() -> None:
    rig = VirtualRig(RIG)
    h = 0.01
    rig.advance(0.5, h)  # a 0.5 s ramp to 10 mm
    assert rig.road_m == h
    assert rig.truth()[2] > 1e-6  # the tire was compressed on the way up
    rig.advance(SETTLE_S, None)  # the road stays at h
    zsusp, vs, zt, vu, _ = rig.truth()
    zu = rig.road_m - zt  # zt = zr − zu
    zs = zu - zsusp  # zsusp = zu − zs
    assert abs(zt) < 1e-6 and abs(zsusp) < 1e-5
    assert zu == pytest.approx(h, abs=1e-6)
    assert zs == pytest.approx(h, abs=1e-5)
    assert abs(vs) < 1e-5 and abs(vu) < 1e-5


def test_zero_time_road_step_jumps_the_tire_deflection() -> None:
    rig = VirtualRig(RIG)
    rig.drive(5.0, True)
    rig.advance(0.02, 0.001)
    before = rig.truth()
    rig.advance(0.0, 0.004)
    after = rig.truth()
    assert after[2] == pytest.approx(before[2] + 0.003, rel=1e-12)  # zt = zr − zu
    assert after[0] == before[0] and after[1] == before[1] and after[3] == before[3]
    assert after[4] == before[4]
    assert rig.road_m == 0.004
    rig.advance(0.0, None)  # no road given: it stays
    assert rig.truth() == after


def test_flat_road_and_open_driver_never_add_energy() -> None:
    rig = VirtualRig(RIG)
    rig.drive(14.0, True)
    rig.advance(0.05, None)  # a 3.5 A push for 50 ms
    rig.drive(0.0, False)
    energies = [energy(rig)]
    for _ in range(2000):
        rig.advance(1e-3, None)
        energies.append(energy(rig))
    e = np.array(energies)
    assert e[0] > 0.05  # measured 0.0701 J
    # every millisecond loses energy (measured: at least 0.22 % of it)
    assert np.all(np.diff(e) < 0.0), np.diff(e).max()
    assert e[-1] < 1e-3 * e[0]  # measured 1.0e-4 after 2 s


def test_same_seed_same_counts_other_seed_other_noise() -> None:
    def readings(seed: int) -> tuple[np.ndarray, list[tuple[float, ...]]]:
        rig = VirtualRig(RIG, seed=seed)
        counts: list[np.ndarray] = []
        states: list[tuple[float, ...]] = []
        for k in range(200):
            rig.drive(6.0 * math.sin(2 * math.pi * 5 * k * 1e-3), True)
            rig.advance(1e-3, 0.002 * math.sin(2 * math.pi * 2 * k * 1e-3))
            counts.append(rig.read(k * 1e-3))
            states.append(rig.truth())
        return np.array(counts), states

    a, truth_a = readings(3)
    b, truth_b = readings(3)
    c, truth_c = readings(4)
    np.testing.assert_array_equal(a, b)
    assert truth_a == truth_b == truth_c  # the noise is in the readings only
    differ = np.mean(a != c, axis=0)
    assert np.all(differ > 0.5), differ  # each channel's noise is several counts


@pytest.mark.parametrize("dt", [-1e-3, math.nan, math.inf])
def test_advance_refuses_a_negative_or_non_finite_interval(dt: float) -> None:
    rig = VirtualRig(RIG)
    with pytest.raises(ValueError, match="dt_s"):
        rig.advance(dt, 0.0)
    assert rig.truth() == (0.0, 0.0, 0.0, 0.0, 0.0) and rig.road_m == 0.0


@pytest.mark.parametrize("split", [False, True])
def test_same_voltage_same_motion_as_the_simulator(split: bool) -> None:
    # open-loop-5hz: 14 V at 5 Hz on the coil, flat road, 2 s; the simulator holds v_coil
    # over each tick, so the virtual rig is driven with the trace's v_coil tick by tick
    scenario = scenario_from_mapping(preset("open-loop-5hz"))
    trace, _ = simulate(scenario, RIG)
    zsusp, i_coil, volts = (trace.column(n) for n in ("zsusp", "i_coil", "v_coil"))
    period = scenario.period_s
    gen = np.random.default_rng(0)
    rig = VirtualRig(RIG)
    got = np.empty((scenario.ticks, 2))
    for k in range(scenario.ticks):
        state = rig.truth()
        got[k] = state[0], state[4]
        rig.drive(float(volts[k]), True)
        if split:  # as a real agent's clock would: two uneven pieces per tick
            first = gen.uniform(0.1, 0.9) * period
            rig.advance(first, 0.0)
            rig.advance(period - first, 0.0)
        else:
            rig.advance(period, 0.0)
    err_z = np.abs(got[:, 0] - zsusp).max() / np.abs(zsusp).max()
    err_i = np.abs(got[:, 1] - i_coil).max() / np.abs(i_coil).max()
    assert np.abs(zsusp).max() > 4e-3  # measured 5.03 mm
    if split:
        # other RK4 steps: measured 4.4e-9 (zsusp) and 1.7e-6 (current) of peak
        assert err_z < 1e-3 and err_i < 1e-3, (err_z, err_i)
    else:
        # one tick is 4 steps of 0.25 ms in both: the same arithmetic (measured 5e-16)
        assert err_z < 1e-12 and err_i < 1e-12, (err_z, err_i)
