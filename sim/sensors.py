"""What the rig's sensors report: the true signals through noise, pick-up, ranges and the ADC.

Every measured channel goes through the one 16-bit ADC (one bipolar range ±U for all
channels, LSB = 2·U/2^bits, docs/physics.md §9):

    load cell   u = k·F + n_F·k·w + m_F·k·sin(2π·f_mains·t),   k = sensitivity·excitation/
                capacity·G [V/N], G = 1 + 49.4 kΩ/RG (AD620);  F_meas = q(u)/k
    transducer  u = (x + range/2)/range·U_exc + n_x·(U_exc/range)·w, clipped to [0, U_exc]
                (at rest in mid-travel);  x_meas = q(u)·range/U_exc − range/2
    accelerom.  u = s·a + n_a·s·w, clipped to ±s·a_range (dynamic part: the 1 g offset of a
                real sensor is removed as a calibration would);  a_meas = q(u)/s

with w ~ N(0, 1) per sample from a seeded generator (drawn by the caller), so a run
is reproducible, and q() the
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
    ADC_INV_LSB,
    ADC_MAX_COUNT,
    TR_RANGE,
    TR_EXC,
    TR_NOISE,
    ACC_SENS,
    ACC_RANGE,
    ACC_NOISE,
) = range(13)
N_SENSORS = 13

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
    v[ADC_INV_LSB] = 1.0 / s.adc_lsb_V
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
def next_word(rng: np.ndarray) -> np.uint64:
    """Next 64 random bits from SplitMix64 (Steele, Lea, Flood 2014); rng is its state."""
    rng[0] += _SPLITMIX_GAMMA
    z = rng[0]
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    word: np.uint64 = z ^ (z >> _S31)
    return word


@kernel
def uniform(rng: np.ndarray) -> float:
    """Next uniform number in (0, 1): the top 53 bits of a word, centred in their cell."""
    u: float = (float(next_word(rng) >> _S11) + 0.5) / _TWO_POW_53
    return u


GAUSS_BITS = 12
_GAUSS_MASK = np.uint64((1 << GAUSS_BITS) - 1)
_GAUSS_SHIFTS = tuple(np.uint64(GAUSS_BITS * j) for j in range(5))


def gauss_table() -> np.ndarray:
    """4096 equally likely standard-normal values: the quantiles Φ⁻¹((k + ½)/4096), scaled
    to unit variance. One 64-bit draw indexes five of them (`normals5`): white Gaussian noise
    at a fraction of the cost of Box-Muller, ample for sensor noise (tails end near 3.7 σ)."""
    from scipy.special import ndtri

    q = ndtri((np.arange(1 << GAUSS_BITS) + 0.5) / (1 << GAUSS_BITS))
    out: np.ndarray = q / np.sqrt(np.mean(q * q))
    return out


@kernel
def normals5(rng: np.ndarray, table: np.ndarray) -> tuple[float, float, float, float, float]:
    """Five independent standard normal numbers from one 64-bit draw and `gauss_table`."""
    z = next_word(rng)
    return (table[int((z >> _GAUSS_SHIFTS[0]) & _GAUSS_MASK)],
            table[int((z >> _GAUSS_SHIFTS[1]) & _GAUSS_MASK)],
            table[int((z >> _GAUSS_SHIFTS[2]) & _GAUSS_MASK)],
            table[int((z >> _GAUSS_SHIFTS[3]) & _GAUSS_MASK)],
            table[int((z >> _GAUSS_SHIFTS[4]) & _GAUSS_MASK)])


@kernel
def adc(u: float, sens: np.ndarray) -> float:
    """Quantise a voltage to the nearest ADC code, clipped to [−2^(b−1), 2^(b−1) − 1] counts."""
    top = sens[ADC_MAX_COUNT]
    counts = math.floor(u * sens[ADC_INV_LSB] + 0.5)
    counts = min(max(counts, -top), top - 1.0)
    volts: float = counts * sens[ADC_LSB]
    return volts


@kernel
def measure_force(force: float, t: float, w: float, sens: np.ndarray) -> float:
    """Load-cell force as the ADC reports it [N], w a standard normal draw (module docstring)."""
    k = sens[LC_V_PER_N]
    u = k * (force + sens[LC_NOISE_N] * w
             + sens[MAINS_N] * math.sin(2.0 * math.pi * sens[MAINS_HZ] * t))
    newtons: float = adc(u, sens) / k
    return newtons


@kernel
def measure_displacement(x: float, w: float, sens: np.ndarray) -> float:
    """Displacement transducer reading [m] of a deviation x from mid-travel."""
    span = sens[TR_RANGE]
    exc = sens[TR_EXC]
    u = (x + 0.5 * span + sens[TR_NOISE] * w) * (exc / span)
    u = min(max(u, 0.0), exc)
    metres: float = adc(u, sens) * (span / exc) - 0.5 * span
    return metres


@kernel
def measure_acceleration(a: float, w: float, sens: np.ndarray) -> float:
    """Accelerometer reading [m/s²] of the dynamic acceleration a, clipped to its range."""
    s = sens[ACC_SENS]
    top = s * sens[ACC_RANGE]
    u = s * (a + sens[ACC_NOISE] * w)
    u = min(max(u, -top), top)
    reading: float = adc(u, sens) / s
    return reading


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
    y: float = coef[1] * u + state[0]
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
