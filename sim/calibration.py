"""Calibration of the rig's ADC counts to SI units, and back, from the rig file's sensors.

A rig agent reports raw counts (docs/rig-protocol.md); the server's rig file
(`sim.params.Sensors`) says what one count is. With LSB = 2·adc_range_V/2^adc_bits [V]:

    force   F [N]    = counts · LSB / k,          k = load_cell_V_per_N (LCCA-250 + AD620)
    zsusp   x [m]    = counts · LSB · range/U_exc − range/2     (RC13, ratiometric 0…U_exc;
    zt      x [m]    = the same                                   a deviation from mid-travel)
    acc_s   a [m/s²] = counts · LSB / s,          s = accelerometer sensitivity [V/(m/s²)]
    acc_u   a [m/s²] = the same

so value = counts·scale + offset per channel. These are the formulas of `sim.sensors`, whose
measured values are exactly count multiples: `to_counts` of a simulated measurement gives an
integer back, and `to_si` of that the measurement again (to rounding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.params import Sensors

RIG_CHANNELS: tuple[str, ...] = ("force", "zsusp", "zt", "acc_s", "acc_u")
"""The channels a rig must report, by these names in its hello (any order, more allowed)."""
CHANNEL_UNITS = {"force": "N", "zsusp": "m", "zt": "m", "acc_s": "m/s²", "acc_u": "m/s²"}
FORCE, ZSUSP, ZT, ACC_S, ACC_U = range(5)


@dataclass(frozen=True)
class Calibration:
    """value = counts·scale + offset, per channel of RIG_CHANNELS; counts within ±2^(bits−1)."""

    scale: tuple[float, ...]
    offset: tuple[float, ...]
    adc_bits: int
    adc_range_V: float

    @classmethod
    def of(cls, sensors: Sensors) -> Calibration:
        lsb = sensors.adc_lsb_V
        span = sensors.transducer_range_m
        per_m = span / sensors.transducer_excitation_V
        acc = lsb / sensors.accelerometer_sensitivity_V_per_m_per_s2
        return cls(
            scale=(lsb / sensors.load_cell_V_per_N, lsb * per_m, lsb * per_m, acc, acc),
            offset=(0.0, -0.5 * span, -0.5 * span, 0.0, 0.0),
            adc_bits=int(sensors.adc_bits),
            adc_range_V=sensors.adc_range_V,
        )

    @property
    def count_range(self) -> tuple[int, int]:
        """The lowest and highest code of the ADC."""
        top = 2 ** (self.adc_bits - 1)
        return -top, top - 1

    def to_si(self, counts: np.ndarray) -> np.ndarray:
        """SI values [N, m, m, m/s², m/s²] of counts in RIG_CHANNELS order."""
        si: np.ndarray = np.asarray(counts, dtype=float) * np.array(self.scale) + np.array(
            self.offset)
        return si

    def to_counts(self, values: np.ndarray) -> np.ndarray:
        """The nearest ADC codes (int64, clipped to the ADC's range) of SI values."""
        raw = (np.asarray(values, dtype=float) - np.array(self.offset)) / np.array(self.scale)
        lo, hi = self.count_range
        counts: np.ndarray = np.clip(np.floor(raw + 0.5), lo, hi).astype(np.int64)
        return counts
