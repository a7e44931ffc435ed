"""The analysis documents of the command line and the HTTP API (SPEC 6, 7): modes, LQR, Bode.

`quartercar modes|lqr|bode` print them; GET /api/modes, /api/lqr, /api/bode return them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.bode import frequency_response
from sim.linear import STATE_NAMES, FloatArray, design_model
from sim.lqr import LqrWeights, design_lqr
from sim.modes import modes
from sim.params import RigConfig


def modes_document(rig: RigConfig) -> dict[str, Any]:
    """{natural_frequencies_rad_s, natural_frequencies_hz, mode_shapes, coordinates}.

    mode_shapes[i] is the mass-normalised shape [zs, zu] of mode i (column i of P, SPEC 1.4).
    """
    result = modes(rig.mechanics)
    return {
        "natural_frequencies_rad_s": result.natural_frequencies_rad_s.tolist(),
        "natural_frequencies_hz": result.natural_frequencies_hz.tolist(),
        "mode_shapes": result.mode_shapes.T.tolist(),
        "coordinates": ["zs", "zu"],
    }


def lqr_document(rig: RigConfig, weights: LqrWeights) -> dict[str, Any]:
    """{K, state, closed_loop_poles as [re, im], weights}; Fa = −K·x (SPEC 1.5)."""
    design = design_lqr(design_model(rig.mechanics), weights)
    return {
        "K": design.K.tolist(),
        "state": list(STATE_NAMES),
        "closed_loop_poles": [[p.real, p.imag] for p in design.closed_loop_poles.tolist()],
        "weights": {
            "q_rattle": weights.q_rattle,
            "q_tire": weights.q_tire,
            "r_force": weights.r_force,
        },
    }


BODE_RESPONSES = ("H_A", "H_RS", "H_TD")


def bode_table(
    rig: RigConfig, weights: LqrWeights, freq: FloatArray
) -> tuple[list[str], list[list[float]]]:
    """Header and rows: freq_hz, six magnitudes, six phases in degrees (wrapped to ±180)."""
    model = design_model(rig.mechanics)
    response = frequency_response(model, design_lqr(model, weights).K, freq)
    names = [f"{loop}_{h}" for loop in ("passive", "active") for h in BODE_RESPONSES]
    values = [getattr(response, name) for name in names]
    columns = [response.freq_hz]
    columns += [np.abs(v) for v in values]
    columns += [np.angle(v, deg=True) for v in values]
    header = ["freq_hz", *names, *(f"{name}_deg" for name in names)]
    return header, np.column_stack(columns).tolist()
