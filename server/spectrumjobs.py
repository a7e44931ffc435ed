"""The jobs of the recorded-run spectrum routes (docs/api.md §Analysis), run in the analysis
pool's worker processes (server.analysispool): they read the run's samples from the store
themselves, compute with sim.spectrum and write the JSON.

The worker reads: it opens the run store's SQLite database read-only (another process owns
the store, server.store; WAL lets readers of other processes see every committed chunk) and
keeps only the columns it needs, chunk by chunk. The web process then only passes the
database's path, the run's record and the query, a few kB, whatever the run's length; the
other way, reading the samples in the web process and pickling them to the worker, costs
the web process the whole read and copy (the measurement: docs/api.md §GET
/api/runs/{run_id}/psd).

    psd_json        GET /api/runs/{id}/psd       Welch PSD of one channel
    response_json   GET /api/runs/{id}/response  measured H_A, H_RS or H_TD against the model
"""

from __future__ import annotations

import contextlib
import json
import math
import sqlite3
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server import spectrummodel
from server.storereads import stored_shape
from server.storevalues import blocks
from sim.errors import ParameterError
from sim.spectrum import MIN_SEGMENT, h1_estimate, psd, sine_point

FloatArray = npt.NDArray[np.float64]
RESPONSES = ("H_A", "H_RS", "H_TD")
SOURCES = ("true", "measured")
OUTPUTS = {  # (column, sign): H_RS = (zs − zu)/żr = −zsusp/żr, H_TD = (zu − zr)/żr = −zt/żr
    ("H_A", "true"): ("acc_s", 1.0), ("H_A", "measured"): ("acc_s_meas", 1.0),
    ("H_RS", "true"): ("zsusp", -1.0), ("H_RS", "measured"): ("zsusp_meas", -1.0),
    ("H_TD", "true"): ("zt", -1.0), ("H_TD", "measured"): ("zt_meas", -1.0),
}
UNITS = {"H_A": "1/s", "H_RS": "s", "H_TD": "s"}
INPUT = "zr"
"""The input column: the road zr [m]; żr's spectrum is jω times its own (module text below)."""


# -- reading -------------------------------------------------------------------------------


@contextlib.contextmanager
def _read_only(database: str) -> Iterator[sqlite3.Connection]:
    uri = Path(database).resolve().as_uri() + "?mode=ro"
    db = sqlite3.connect(uri, uri=True, timeout=10.0)
    try:
        db.execute("BEGIN")  # one snapshot for the whole read
        yield db
    finally:
        db.close()


def read_columns(database: str, run_id: int, names: Sequence[str], stop: int
                 ) -> dict[str, FloatArray]:
    """Rows 0 … stop − 1 of the named columns of the run (stop clipped to what is stored),
    each as a float64 array, read chunk by chunk so that only those columns are kept."""
    with _read_only(database) as db:
        shape = stored_shape(db, run_id)
        if shape is None:
            raise ParameterError("run_id", f"run {run_id} is not in the store")
        stored, columns = shape
        stop = min(stop, stored)
        index = [columns.index(name) for name in names]
        out = np.empty((stop, len(index)))
        at = 0
        for first, rows in blocks(db, run_id, 0, stop, len(columns)):
            if first != at:
                raise RuntimeError(f"run {run_id}: rows from {at} are missing")
            take = rows[: stop - first, index]
            out[at: at + len(take)] = take
            at += len(take)
    if at != stop:
        raise RuntimeError(f"run {run_id}: {stop} rows recorded, {at} stored")
    return {name: out[:, i] for i, name in enumerate(names)}


# -- checks shared with the routes -----------------------------------------------------------


def segment_samples(segment_s: float | None, n: int, rate_hz: float) -> int | None:
    """segment_s [s] as samples (None: the default), or ParameterError naming segment_s with
    its range for this run: MIN_SEGMENT samples to the n samples recorded. ParameterError
    "run_id" when the run has fewer than MIN_SEGMENT samples."""
    if n < MIN_SEGMENT:
        raise ParameterError("run_id", f"the run has {n} samples recorded; a spectrum needs at "
                             f"least {MIN_SEGMENT} ({MIN_SEGMENT / rate_hz:g} s at "
                             f"{rate_hz:g} Hz)")
    if segment_s is None:
        return None
    samples = round(segment_s * rate_hz)
    if not MIN_SEGMENT <= samples <= n:
        raise ParameterError("segment_s", f"must be >= {MIN_SEGMENT / rate_hz:g} s "
                             f"({MIN_SEGMENT} samples at {rate_hz:g} Hz) and <= "
                             f"{n / rate_hz:g} s (the {n} samples recorded), got {segment_s:g}")
    return samples


def psd_unit(unit: str) -> str:
    """The unit of a PSD of a signal in `unit`: m → m²/Hz, m/s² → (m/s²)²/Hz, 1 → 1/Hz."""
    if unit == "1":
        return "1/Hz"
    plain = all(c.isalpha() for c in unit)
    return f"{unit}²/Hz" if plain else f"({unit})²/Hz"


def _json(document: dict[str, Any]) -> bytes:
    return json.dumps(document, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).encode()


def _finite(values: FloatArray) -> list[float | None]:
    """A list for JSON, non-finite values as null."""
    return [float(v) if math.isfinite(v) else None for v in values.tolist()]


def _live_note(run: dict[str, Any]) -> list[str]:
    if run["status"] in ("queued", "running"):
        return [f"run {run['id']} is {run['status']}: the {run['n_samples']} samples stored "
                "so far"]
    return []


# -- the jobs --------------------------------------------------------------------------------


def warm() -> None:
    """The computations of both jobs once on a tiny signal (the analysis pool's warm-up):
    their imports, scipy.signal's above all, are then done before the first request."""
    t = np.arange(MIN_SEGMENT * 2) / 1000.0
    x, y = np.sin(2 * np.pi * 50.0 * t), np.cos(2 * np.pi * 50.0 * t)
    psd(x, 1000.0)
    h1_estimate(x, y, 1000.0)
    sine_point(x, y, 1000.0, 50.0)
    spectrummodel.model_document(
        {"id": 0, "scenario": {"controller": {"kind": "passive"}},
         "parameters": {}, "events": []}, "H_A", np.array([1.0]))


def psd_json(database: str, run: dict[str, Any], channel: str, unit: str,
             segment_s: float | None, detrend: str) -> bytes:
    """GET /api/runs/{id}/psd: Welch's PSD of `channel` of the run (sim.spectrum.psd)."""
    n, rate = int(run["n_samples"]), float(run["rate_hz"])
    segment = segment_samples(segment_s, n, rate)
    x = read_columns(database, int(run["id"]), [channel], n)[channel]
    finite = np.isfinite(x)
    if not np.all(finite):
        raise ParameterError("channel", f"{channel} has {x.size - int(finite.sum())} "
                             f"non-finite sample(s) of {x.size} in run {run['id']} "
                             "(not recorded by this test)")
    p = psd(x, rate, segment, detrend)
    return _json({
        "run": run["id"], "name": run["name"], "channel": channel, "unit": unit,
        "psd_unit": psd_unit(unit), "rate_hz": rate, "n_samples": int(x.size),
        "live": run["status"] in ("queued", "running"),
        "segment_s": p.segment / rate, "n_segments": p.n_segments, "detrend": detrend,
        "window": "hann", "overlap": 0.5,
        "f_hz": p.f_hz.tolist(), "psd": p.psd.tolist(), "rms": p.rms,
        "rms_time": float(np.std(x)) if detrend == "constant" else None,
        "notes": _live_note(run),
    })


def _wrap_deg(deg: FloatArray) -> FloatArray:
    """Angles into (−180, 180] [°]."""
    return np.asarray(180.0 - np.mod(180.0 - deg, 360.0), dtype=np.float64)


def response_json(database: str, run: dict[str, Any], response: str, source: str,
                  segment_s: float | None) -> bytes:
    """GET /api/runs/{id}/response: the measured `response` to road velocity and the model's
    at the same frequencies (docs/physics.md §19).

    Measured against the road zr, then referred to żr: żr(jω) = jω·zr(jω), so
    H = H_zr/(j·2πf) (magnitude ÷ 2πf, phase − 90°), exact for the sine fit and for H1.
    """
    road = spectrummodel.road_of(run)
    rate, n = float(run["rate_hz"]), int(run["n_samples"])
    column, sign = OUTPUTS[(response, source)]
    if column not in run["columns"]:
        raise ParameterError("source", f"run {run['id']} has no {column} column; use "
                             f"source={'true' if source == 'measured' else 'measured'}")
    segment = segment_samples(segment_s, n, rate) if road.kind == "chirp" else None
    cols = read_columns(database, int(run["id"]), [INPUT, column], n)
    start = min(n, math.ceil(road.start_s * rate - 1e-9))
    x, y = cols[INPUT][start:], sign * cols[column][start:]
    doc: dict[str, Any] = {
        "run": run["id"], "name": run["name"], "response": response,
        "unit": UNITS[response], "source": source, "input": INPUT, "output": column,
        "output_sign": sign, "rate_hz": rate, "n_samples": n,
        "live": run["status"] in ("queued", "running"), "road": road.describe(),
        "kind": road.kind, "notes": _live_note(run),
    }
    if road.kind == "sine":
        f0 = float(road.frequency_hz)
        point = sine_point(x, y, rate, f0)
        f = np.array([f0])
        h = np.array([point.H])
        doc["residual"] = {"input": point.residual_x, "output": point.residual_y}
        doc["window"] = {"start_s": (start + x.size - point.samples) / rate,
                         "end_s": (start + x.size) / rate, "periods": point.periods}
    else:
        lo, hi = sorted((float(road.f0_hz), float(road.f1_hz)))
        est = h1_estimate(x, y, rate, segment)
        band = (est.f_hz >= lo) & (est.f_hz <= hi) & (est.f_hz > 0.0)
        if not np.any(band):
            raise ParameterError("segment_s", f"no frequency of the spectrum falls in the "
                                 f"chirp's band {lo:g}-{hi:g} Hz with segments of "
                                 f"{est.segment / rate:g} s: use longer segments")
        f, h = est.f_hz[band], est.H[band]
        doc.update(coherence=est.coherence[band].tolist(), segment_s=est.segment / rate,
                   n_segments=est.n_segments, band_hz=[lo, hi])
    h_velocity = h / (2j * math.pi * f)
    doc["f_hz"] = f.tolist()
    doc["magnitude"] = _finite(np.abs(h_velocity))
    doc["phase_deg"] = _finite(_wrap_deg(np.angle(h_velocity, deg=True)))
    doc["model"] = spectrummodel.model_document(run, response, f)
    doc["notes"] = doc["notes"] + doc["model"].pop("notes")
    return _json(doc)
