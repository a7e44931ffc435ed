"""What each trace column is: its unit and a one-line meaning (docs/physics.md §17, §18).

The names and units are the simulator's (`sim.simulator.COLUMNS`, `UNITS`) and the network
rig's (`sim.rigloop.RIG_COLUMNS`, `RIG_UNITS`); MEANINGS says, per column, what its value at
tick k is, so that a saved trace can say what it holds (the server's run metadata, GET
/api/runs/{id}/metadata). t_k = k / f for tick k at the control rate f.
"""

from __future__ import annotations

from collections.abc import Sequence

from sim.rigloop import RIG_COLUMNS, RIG_UNITS

MEANINGS = {
    "t": "time of tick k, t_k = k / f (f the control rate)",
    "zr": "road height under the tire at t_k",
    "zs": "sprung-mass (body) position, zu − zsusp",
    "zu": "unsprung-mass (wheel) position, zr − zt",
    "vs": "sprung-mass velocity żs (a rig: the Kalman estimate)",
    "vu": "unsprung-mass velocity żu (a rig: the Kalman estimate)",
    "zsusp": "suspension deflection zu − zs, from static equilibrium",
    "zt": "tire deflection zr − zu, from static equilibrium",
    "acc_s": "sprung-mass acceleration z̈s, right limit (the force acting from t_k)",
    "acc_u": "unsprung-mass acceleration z̈u, right limit",
    "f_cmd": "force the outer controller demands (0 passive; NaN for position_pid and "
             "open_loop)",
    "f_act": "actuator force: ideal, held over [t_k, t_k+1); voice coil, Kf·i(t_k); a rig, "
             "the load cell unfiltered",
    "f_meas": "load-cell reading, after the filter when one is on",
    "v_coil": "coil voltage held over [t_k, t_k+1) (0 with the ideal actuator)",
    "i_coil": "coil current at t_k (NaN on a rig, which does not measure it)",
    "duty": "MD10C driver duty in [−1, 1]",
    "zsusp_ref": "position reference of position_pid (NaN otherwise)",
    "f_tire": "dynamic tire force Ft = kt·zt, liftoff-aware",
    "zsusp_meas": "suspension transducer reading of zsusp",
    "zt_meas": "tire transducer reading of zt",
    "acc_s_meas": "body accelerometer reading of z̈s, left limit",
    "acc_u_meas": "wheel accelerometer reading of z̈u, left limit",
    "stale": "1 when the rig sent no fresh sample for this tick (the last one held), else 0",
    "zsusp_true": "the virtual rig's true zsusp (NaN on hardware)",
    "vs_true": "the virtual rig's true żs (NaN on hardware)",
    "zt_true": "the virtual rig's true zt (NaN on hardware)",
    "vu_true": "the virtual rig's true żu (NaN on hardware)",
    "i_coil_true": "the virtual rig's true coil current (NaN on hardware)",
}
"""One line per column of RIG_COLUMNS (which holds every simulator column)."""

if set(MEANINGS) != set(RIG_COLUMNS):  # pragma: no cover (a column added without its line)
    raise RuntimeError(f"MEANINGS and RIG_COLUMNS differ: {set(MEANINGS) ^ set(RIG_COLUMNS)}")


def describe(names: Sequence[str]) -> list[dict[str, str]]:
    """[{name, unit, meaning}] of the columns named, in their order; a name neither the
    simulator nor a network rig has gets unit "" and meaning "" (KeyError never)."""
    return [{"name": name, "unit": RIG_UNITS.get(name, ""), "meaning": MEANINGS.get(name, "")}
            for name in names]
