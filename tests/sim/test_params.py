"""Rig parameters: thesis defaults, static deflections m·g/k, validation, rig-file mapping."""

from __future__ import annotations

import pytest

from sim.errors import ParameterError
from sim.params import Limits, Link, Mechanics, RigConfig


def test_defaults_are_the_thesis_values() -> None:
    m = Mechanics()
    assert (m.sprung_mass_kg, m.unsprung_mass_kg) == (7.088, 2.305)
    assert (m.suspension_stiffness_N_per_m, m.tire_stiffness_N_per_m) == (1157.25, 16618.0)
    assert (m.damper_coulomb_N, m.damper_slope_s_per_m, m.damper_viscous_Ns_per_m) == (
        10.5, 100.0, 25.0)
    assert m.tire_liftoff is False


def test_static_deflections_are_m_g_over_k() -> None:
    m = Mechanics()
    assert m.static_suspension_deflection_m == pytest.approx(7.088 * 9.81 / 1157.25)
    assert m.static_suspension_deflection_m == pytest.approx(0.0601, abs=1e-4)  # 60.1 mm
    assert m.static_tire_deflection_m == pytest.approx((7.088 + 2.305) * 9.81 / 16618)
    assert m.static_tire_deflection_m == pytest.approx(0.0055, abs=1e-4)  # 5.5 mm
    assert m.static_tire_load_N == pytest.approx(92.1, abs=0.05)


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"rig": {"sprung_mass_kg": -3.0}},
         r"rig\.sprung_mass_kg: must be > 0 and <= 10000, got -3"),
        ({"rig": {"sprung_mass_kg": "heavy"}}, r"rig\.sprung_mass_kg: must be a number"),
        ({"rig": {"tire_liftoff": 1}}, r"rig\.tire_liftoff: must be true or false"),
        ({"sensors": {"adc_bits": 12.5}}, r"sensors\.adc_bits: must be a whole number"),
        ({"rig": {"spring": 1.0}}, r"rig\.spring: is not a known field"),
        ({"limits": {"force_limit_N": 0.0}}, r"limits\.force_limit_N: must be > 0"),
        ({"motor": {}}, r"motor: is not a rig-file section"),
        ({"rig": {"gravity_m_per_s2": float("nan")}}, r"rig\.gravity_m_per_s2: must be finite"),
        ({"link": {"max_loss_fraction": 0.0}}, r"link\.max_loss_fraction: must be > 0 and <= 1"),
        ({"link": {"max_loss_fraction": 1.5}}, r"link\.max_loss_fraction: must be > 0 and <= 1"),
        ({"link": {"max_rtt_ms": -1}}, r"link\.max_rtt_ms: must be > 0 and <= 1000"),
        ({"link": {"window_s": 0.001}}, r"link\.window_s: must be >= 0\.01 and <= 60"),
        ({"link": {"window_s": 0.03}},
         r"link\.window_s: must be at least twice link\.max_rtt_ms \(0\.04 s.*got 0\.03"),
    ],
)
def test_bad_rig_values_name_the_field_and_the_range(values: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        RigConfig.from_mapping(values)


def test_rig_file_overrides_only_what_it_names() -> None:
    rig = RigConfig.from_mapping({"rig": {"sprung_mass_kg": 8, "tire_liftoff": True},
                                  "limits": {"force_limit_N": 150}})
    assert rig.mechanics.sprung_mass_kg == 8.0
    assert rig.mechanics.tire_liftoff is True
    assert rig.mechanics.unsprung_mass_kg == 2.305
    assert rig.limits == Limits(force_limit_N=150.0)


def test_describe_lists_every_parameter_with_unit_and_source() -> None:
    rows = RigConfig().describe()
    assert set(rows) == {"rig", "actuator", "sensors", "limits", "link"}
    coil = {r["name"]: r for r in rows["actuator"]}
    assert coil["force_constant_N_per_A"]["source"] == "estimate"
    assert coil["force_constant_N_per_A"]["unit"] == "N/A"
    assert all(r["unit"] is not None and r["doc"] for section in rows.values() for r in section)


def test_the_link_quality_limits_default_and_override() -> None:
    link = Link()
    assert (link.max_rtt_ms, link.max_loss_fraction, link.window_s) == (20.0, 0.2, 1.0)
    tight = RigConfig.from_mapping({"link": {"max_rtt_ms": 5, "window_s": 0.5}}).link
    assert (tight.max_rtt_ms, tight.max_loss_fraction, tight.window_s) == (5.0, 0.2, 0.5)
