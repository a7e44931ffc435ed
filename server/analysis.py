"""The analysis documents of the command line and the HTTP API: modes, LQR, Bode
(docs/cli.md, docs/api.md §Analysis).

`quartercar modes|lqr|bode` print them; GET /api/modes, /api/lqr, /api/bode return them,
computed and JSON-encoded in a worker process (server.analysispool) by the `*_json` jobs
below, so that neither the numbers nor the encoding of a large answer runs in the web
process. The jobs compute from the same functions as the command line: the same numbers.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from sim.bode import frequency_response
from sim.linear import STATE_NAMES, FloatArray, design_model
from sim.lqr import LqrWeights, design_lqr
from sim.modes import modes
from sim.params import RigConfig


def modes_document(rig: RigConfig) -> dict[str, Any]:
    """{natural_frequencies_rad_s, natural_frequencies_hz, mode_shapes, coordinates}.

    mode_shapes[i] is the mass-normalised shape [zs, zu] of mode i (column i of P,
    docs/physics.md §5).
    """
    result = modes(rig.mechanics)
    return {
        "natural_frequencies_rad_s": result.natural_frequencies_rad_s.tolist(),
        "natural_frequencies_hz": result.natural_frequencies_hz.tolist(),
        "mode_shapes": result.mode_shapes.T.tolist(),
        "coordinates": ["zs", "zu"],
    }


def lqr_document(rig: RigConfig, weights: LqrWeights) -> dict[str, Any]:
    """{K, state, closed_loop_poles as [re, im], weights}; Fa = −K·x (docs/physics.md §6)."""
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


def bode_columns(rig: RigConfig, weights: LqrWeights, freq: FloatArray
                 ) -> dict[str, FloatArray]:
    """freq_hz, six magnitudes, six phases in degrees (wrapped to ±180), by column name:
    passive and active H_A = z̈s/żr [1/s], H_RS = (zs − zu)/żr and H_TD = (zu − zr)/żr [s]."""
    model = design_model(rig.mechanics)
    response = frequency_response(model, design_lqr(model, weights).K, freq)
    names = [f"{loop}_{h}" for loop in ("passive", "active") for h in BODE_RESPONSES]
    values = [getattr(response, name) for name in names]
    columns: dict[str, FloatArray] = {"freq_hz": np.asarray(response.freq_hz, dtype=float)}
    columns.update((name, np.abs(v)) for name, v in zip(names, values, strict=True))
    columns.update((f"{name}_deg", np.angle(v, deg=True))
                   for name, v in zip(names, values, strict=True))
    return columns


def bode_table(
    rig: RigConfig, weights: LqrWeights, freq: FloatArray
) -> tuple[list[str], list[list[float]]]:
    """Header and rows of `bode_columns` (the CSV of `quartercar bode`)."""
    columns = bode_columns(rig, weights, freq)
    return list(columns), np.column_stack(list(columns.values())).tolist()


# -- the jobs of the analysis routes (run in a worker process; JSON bytes out) --------------


def _json(document: dict[str, Any]) -> bytes:
    """Compact JSON, as the API's other answers (FastAPI's JSONResponse) are written."""
    return json.dumps(document, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).encode()


def modes_json(rig: RigConfig) -> bytes:
    """GET /api/modes: `modes_document` as JSON."""
    return _json(modes_document(rig))


def lqr_json(rig: RigConfig, weights: LqrWeights) -> bytes:
    """GET /api/lqr: `lqr_document` as JSON."""
    return _json(lqr_document(rig, weights))


def bode_json(rig: RigConfig, weights: LqrWeights, f_min_hz: float, f_max_hz: float,
              points: int) -> bytes:
    """GET /api/bode: one array per column of `bode_columns` at `points` log-spaced
    frequencies from f_min_hz to f_max_hz, as JSON. ParameterError for a bad range."""
    from sim.bode import log_frequencies

    columns = bode_columns(rig, weights, log_frequencies(f_min_hz, f_max_hz, points))
    return _json({name: column.tolist() for name, column in columns.items()})
