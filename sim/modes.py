"""Undamped natural frequencies and mass-normalised mode shapes (docs/physics.md §5, eqs 4.1-4.4).

For z = [zs, zu] and M, K of eq 3.6 (sim.linear.mass_stiffness):

    det(K − ω²·M) = 0                        (eq 4.1)
    (K − ωᵢ²·M)·φᵢ = 0                       (eq 4.2)
    Pᵀ·M·P = I,   Pᵀ·K·P = Λ = diag(ωᵢ²)     (eqs 4.3, 4.4),  P = [φ1 φ2]

Solved as the symmetric eigenproblem of M^(−1/2)·K·M^(−1/2) (M is diagonal), with numpy only.
With the thesis defaults: 12.346 and 87.877 rad/s (body bounce 1.965 Hz, wheel hop 13.986 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.linear import FloatArray, mass_stiffness
from sim.params import Mechanics


@dataclass(frozen=True, eq=False)
class Modes:
    """Natural frequencies [rad/s], ascending, and the modal matrix P (columns φᵢ, rows zs, zu).

    P is mass-normalised (Pᵀ·M·P = I, units 1/√kg). Sign convention: every mode shape has a
    positive zs entry (it is never zero while ks > 0: K's first row would force φu = 0 too).
    So mode 1 (body bounce) has zs, zu in phase; mode 2 (wheel hop) has zu opposite to zs.
    """

    natural_frequencies_rad_s: FloatArray
    mode_shapes: FloatArray

    @property
    def natural_frequencies_hz(self) -> FloatArray:
        """ωᵢ/(2π) [Hz]."""
        return self.natural_frequencies_rad_s / (2.0 * math.pi)


def modes(mech: Mechanics) -> Modes:
    """Solve eqs 4.1-4.4 for ``mech``; see Modes for the ordering and the sign convention."""
    M, K = mass_stiffness(mech)
    m_inv_sqrt = 1.0 / np.sqrt(np.diag(M))
    K_tilde = K * np.outer(m_inv_sqrt, m_inv_sqrt)  # M^(−1/2)·K·M^(−1/2), symmetric
    omega_sq, V = np.linalg.eigh(K_tilde)  # ascending eigenvalues, orthonormal V
    P = m_inv_sqrt[:, None] * V  # Pᵀ·M·P = Vᵀ·V = I
    P = P * np.where(P[0] < 0.0, -1.0, 1.0)  # zs entry positive (nonzero for ks > 0)
    frequencies = np.sqrt(omega_sq)
    frequencies.setflags(write=False)
    P.setflags(write=False)
    return Modes(natural_frequencies_rad_s=frequencies, mode_shapes=P)
