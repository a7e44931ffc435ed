"""The linear design model: the single source of A, B, L for LQR, Bode and the gain gate.

State x = [zsusp, żs, zt, żu] (eq 3.10), deviations from static equilibrium, with
zsusp = zu − zs (suspension compression, docs/physics.md §1) and zt = zr − zu (tire compression);
input Fa [N] (> 0 pushes the sprung mass up and the unsprung mass down, eq 3.5);
disturbance road velocity żr [m/s]:

    ẋ = A·x + B·Fa + L·żr                                            (eq 3.9, gravity removed)

from the linear equations of motion (docs/physics.md §3 with Fd → bs·v, Ff2 → b1·żs, Ff1 → b2·żu and
tire damping bt):

    żsusp   = żu − żs                                                       (eq 3.11)
    ms·z̈s  =  ks·zsusp + bs·(żu − żs) − b1·żs + Fa                          (eq 3.12)
    żt      = żr − żu                                                       (eq 3.13)
    mu·z̈u  = −ks·zsusp − bs·(żu − żs) − b2·żu + kt·zt + bt·(żr − żu) − Fa   (eq 3.14)

so that

        ⎡   0        −1            0        1              ⎤        ⎡  0    ⎤       ⎡ 0     ⎤
    A = ⎢  ks/ms   −(bs+b1)/ms     0        bs/ms          ⎥    B = ⎢  1/ms ⎥   L = ⎢ 0     ⎥
        ⎢   0         0            0       −1              ⎥        ⎢  0    ⎥       ⎢ 1     ⎥
        ⎣ −ks/mu    bs/mu        kt/mu   −(bs+b2+bt)/mu    ⎦        ⎣ −1/mu ⎦       ⎣ bt/mu ⎦

Differences from the printed thesis, on purpose: the thesis's A (3.15) has row 1
[0 1 0 −1], i.e. zsusp = zs − zu; docs/physics.md §1 fixes zsusp = zu − zs, hence [0 −1 0 1] here.
Eqs 3.12/3.14 print −Fa/ms and +Fa/mu; we follow eq 3.5 (H3 = [1, −1]ᵀ), so
B = [0, 1/ms, 0, −1/mu]ᵀ. L's zt entry is +1 (żt = żr − żu; the thesis prints −1) and tire
damping adds bt/mu to L's last entry. Gravity (D·g of eq 3.9) cancels in deviations from
static equilibrium.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim import validate
from sim.errors import ParameterError
from sim.params import Mechanics

FloatArray = npt.NDArray[np.float64]

STATE_NAMES: tuple[str, str, str, str] = ("zsusp", "vs", "zt", "vu")
"""Names of the state entries, in order: zsusp [m], żs [m/s], zt [m], żu [m/s]."""


def _frozen(field: str, value: object, shape: tuple[int, ...]) -> FloatArray:
    """A read-only float64 copy of ``value`` with ``shape`` and finite entries, else raise."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            field, f"must be a real array of shape {shape}, got {validate.shown(value)}"
        ) from exc
    if array.shape != shape:
        raise ParameterError(field, f"must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ParameterError(field, "must have finite entries only")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class LinearModel:
    """ẋ = A·x + B·Fa + L·żr and z̈s = Ca·x + Da·Fa, state order STATE_NAMES (docs/physics.md §1).

    A [1/s, 1/s², …] (4, 4); B (4,) per newton; L (4,) per m/s of road velocity; Ca (4,) and
    Da [1/kg] are the z̈s row of A and B (Ca·x + Da·Fa in m/s²; L's z̈s entry is 0, so road
    velocity does not enter z̈s directly). Arrays are read-only copies; equality is identity.
    """

    A: FloatArray
    B: FloatArray
    L: FloatArray
    Ca: FloatArray
    Da: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "A", _frozen("A", self.A, (4, 4)))
        object.__setattr__(self, "B", _frozen("B", self.B, (4,)))
        object.__setattr__(self, "L", _frozen("L", self.L, (4,)))
        object.__setattr__(self, "Ca", _frozen("Ca", self.Ca, (4,)))
        object.__setattr__(self, "Da", float(_frozen("Da", self.Da, ())))


def design_model(mech: Mechanics) -> LinearModel:
    """A, B, L, Ca, Da of the linear design model for ``mech`` (eqs 3.9-3.18, module doc)."""
    ms = mech.sprung_mass_kg
    mu = mech.unsprung_mass_kg
    ks = mech.suspension_stiffness_N_per_m
    kt = mech.tire_stiffness_N_per_m
    bs = mech.linear_damping_Ns_per_m
    b1 = mech.linear_sprung_friction_Ns_per_m
    b2 = mech.linear_unsprung_friction_Ns_per_m
    bt = mech.tire_damping_Ns_per_m
    A = np.array(
        [
            [0.0, -1.0, 0.0, 1.0],
            [ks / ms, -(bs + b1) / ms, 0.0, bs / ms],
            [0.0, 0.0, 0.0, -1.0],
            [-ks / mu, bs / mu, kt / mu, -(bs + b2 + bt) / mu],
        ]
    )
    B = np.array([0.0, 1.0 / ms, 0.0, -1.0 / mu])
    L = np.array([0.0, 0.0, 1.0, bt / mu])
    return LinearModel(A=A, B=B, L=L, Ca=A[1], Da=float(B[1]))


def mass_stiffness(mech: Mechanics) -> tuple[FloatArray, FloatArray]:
    """M [kg] and K [N/m] of eq 3.6 for z = [zs, zu] (eq 3.7).

    M = diag(ms, mu),  K = [[ks, −ks], [−ks, ks + kt]]: M·z̈ + C·ż + K·z = H1·zr + … (eq 3.5).
    """
    ms = mech.sprung_mass_kg
    mu = mech.unsprung_mass_kg
    ks = mech.suspension_stiffness_N_per_m
    kt = mech.tire_stiffness_N_per_m
    M = np.array([[ms, 0.0], [0.0, mu]])
    K = np.array([[ks, -ks], [-ks, ks + kt]])
    return M, K
