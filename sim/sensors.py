"""What the rig's sensors report: the true signals through noise, pick-up, ranges and the ADC.

Every measured channel goes through the one 16-bit ADC (one bipolar range ±U for all
channels, LSB = 2·U/2^bits, SPEC 3 / hardware-notes):

    load cell   u = k·F + n_F·k·w + m_F·k·sin(2π·f_mains·t),   k = sensitivity·excitation/
                capacity·G [V/N], G = 1 + 49.4 kΩ/RG (AD620);  F_meas = q(u)/k
    transducer  u = (x + range/2)/range·U_exc + n_x·(U_exc/range)·w, clipped to [0, U_exc]
                (at rest in mid-travel);  x_meas = q(u)·range/U_exc − range/2
    accelerom.  u = s·a + n_a·s·w, clipped to ±s·a_range (dynamic part: the 1 g offset of a
                real sensor is removed as a calibration would);  a_meas = q(u)/s

with w ~ N(0, 1) per sample from a seeded generator, so a run is reproducible, and q() the
ADC: round to the nearest count, clipped to the converter's codes. The optional low-pass
of the load-cell signal is a second-order Butterworth at the control rate.
"""

from __future__ import annotations

import math

import numpy as np

from sim.jit import kernel
from sim.params import Sensors

# Layout of the sensor vector handed to the compiled code (see `sensor_vector`).
(
    LC_V_PER_N,
    LC_NOISE_N,
    MAINS_N,
    MAINS_HZ,
    ADC_LSB,
    ADC_MAX_COUNT,
    TR_RANGE,
    TR_EXC,
    TR_NOISE,
    ACC_SENS,
    ACC_RANGE,
    ACC_NOISE,
) = range(12)
N_SENSORS = 12

_SPLITMIX_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO_POW_53 = 9007199254740992.0


def sensor_vector(s: Sensors) -> np.ndarray:
    """Pack the sensor chain for the compiled code, in the order of the index constants."""
    v = np.zeros(N_SENSORS)
    v[LC_V_PER_N] = s.load_cell_V_per_N
    v[LC_NOISE_N] = s.load_cell_noise_N
    v[MAINS_N] = s.mains_pickup_N
    v[MAINS_HZ] = s.mains_frequency_hz
    v[ADC_LSB] = s.adc_lsb_V
    v[ADC_MAX_COUNT] = math.pow(2.0, s.adc_bits - 1.0)
    v[TR_RANGE] = s.transducer_range_m
    v[TR_EXC] = s.transducer_excitation_V
    v[TR_NOISE] = s.transducer_noise_m
    v[ACC_SENS] = s.accelerometer_sensitivity_V_per_m_per_s2
    v[ACC_RANGE] = s.accelerometer_range_m_per_s2
    v[ACC_NOISE] = s.accelerometer_noise_m_per_s2
    return v


def new_rng(seed: int) -> np.ndarray:
    """The generator's state: one uint64 word (SplitMix64), from a seed in [0, 2^63)."""
    return np.array([seed], dtype=np.uint64)


@kernel
def uniform(rng: np.ndarray) -> float:
    """Next uniform number in (0, 1) from SplitMix64 (Steele, Lea, Flood 2014)."""
    rng[0] += _SPLITMIX_GAMMA
    z = rng[0]
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    z = z ^ (z >> _S31)
    return (float(z >> _S11) + 0.5) / _TWO_POW_53


@kernel
def normal(rng: np.ndarray) -> float:
    """Standard normal number by the Box-Muller transform of two uniforms."""
    u1 = uniform(rng)
    u2 = uniform(rng)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@kernel
def adc(u: float, sens: np.ndarray) -> float:
    """Quantise a voltage to the nearest ADC code, clipped to [−2^(b−1), 2^(b−1) − 1] counts."""
    top = sens[ADC_MAX_COUNT]
    counts = math.floor(u / sens[ADC_LSB] + 0.5)
    counts = min(max(counts, -top), top - 1.0)
    return counts * sens[ADC_LSB]


@kernel
def measure_force(force: float, t: float, sens: np.ndarray, rng: np.ndarray) -> float:
    """Load-cell force as the ADC reports it [N] (module docstring)."""
    k = sens[LC_V_PER_N]
    u = k * force + sens[LC_NOISE_N] * k * normal(rng)
    u += sens[MAINS_N] * k * math.sin(2.0 * math.pi * sens[MAINS_HZ] * t)
    return adc(u, sens) / k


@kernel
def measure_displacement(x: float, sens: np.ndarray, rng: np.ndarray) -> float:
    """Displacement transducer reading [m] of a deviation x from mid-travel."""
    span = sens[TR_RANGE]
    exc = sens[TR_EXC]
    u = (x + 0.5 * span) / span * exc + sens[TR_NOISE] * exc / span * normal(rng)
    u = min(max(u, 0.0), exc)
    return adc(u, sens) * span / exc - 0.5 * span


@kernel
def measure_acceleration(a: float, sens: np.ndarray, rng: np.ndarray) -> float:
    """Accelerometer reading [m/s²] of the dynamic acceleration a, clipped to its range."""
    s = sens[ACC_SENS]
    top = s * sens[ACC_RANGE]
    u = s * a + sens[ACC_NOISE] * s * normal(rng)
    u = min(max(u, -top), top)
    return adc(u, sens) / s


def butterworth_coefficients(cutoff_hz: float | None, rate_hz: float) -> np.ndarray:
    """[on, b0, b1, b2, a1, a2] of a 2nd-order Butterworth low-pass (bilinear, pre-warped).

    ``cutoff_hz`` None gives a pass-through (on = 0). The caller validates the cutoff against
    the Nyquist frequency.
    """
    from scipy import signal

    c = np.zeros(6)
    if cutoff_hz is None:
        return c
    b, a = signal.butter(2, cutoff_hz, btype="low", fs=rate_hz)
    c[:] = (1.0, b[0], b[1], b[2], a[1], a[2])
    return c


@kernel
def lowpass(u: float, coef: np.ndarray, state: np.ndarray) -> float:
    """One sample through the biquad ``coef`` (direct form II transposed, ``state`` of 2)."""
    if coef[0] == 0.0:
        return u
    y = coef[1] * u + state[0]
    state[0] = coef[2] * u - coef[4] * y + state[1]
    state[1] = coef[3] * u - coef[5] * y
    return y


def prime_lowpass(coef: np.ndarray, state: np.ndarray, u0: float) -> None:
    """Set the filter state to its steady state for a constant input u0 (no start transient)."""
    if coef[0] == 0.0:
        return
    b0, b1, b2, a1, a2 = coef[1:]
    gain = (b0 + b1 + b2) / (1.0 + a1 + a2)
    y = gain * u0
    state[1] = b2 * u0 - a2 * y
    state[0] = b1 * u0 - a1 * y + state[1]
