"""server/tracecsv.py: the one CSV format of a trace (docs/physics.md §17)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from server import tracecsv
from sim.simulator import COLUMNS


def awkward_trace(n: int, seed: int = 1) -> np.ndarray:
    """Values over the whole float64 range, with NaN, ±inf, −0.0 and the smallest subnormal."""
    rng = np.random.default_rng(seed)
    data = rng.standard_normal((n, len(COLUMNS))) * 10.0 ** rng.integers(-300, 300, (n, 1))
    data[3, 4], data[9, 0], data[11, 1], data[20, 2], data[29, 5] = (
        np.nan, np.inf, -np.inf, -0.0, 5e-324,
    )  # fmt: skip
    return data


def by_definition(data: np.ndarray) -> str:
    """docs/physics.md §17 as written: the header, then each value as repr of its Python float."""
    lines = [",".join(COLUMNS)] + [",".join(repr(float(v)) for v in row) for row in data]
    return "\n".join(lines) + "\n"


def test_header_is_the_simulator_columns() -> None:
    assert tracecsv.header_line() == ",".join(COLUMNS) + "\n"
    assert tracecsv.header_line(["t", "zs"]) == "t,zs\n"


@pytest.mark.parametrize("name", ["a,b", 'a"b', "a\nb", "a\rb", ""])
def test_header_refuses_names_that_would_break_the_csv(name: str) -> None:
    with pytest.raises(ValueError, match="plain CSV header field"):
        tracecsv.header_line(["t", name])


@pytest.mark.parametrize("chunk_rows", [1, 7, 30, 31, tracecsv.CHUNK_ROWS])
def test_write_is_the_definition_whatever_the_chunking(chunk_rows: int) -> None:
    data = awkward_trace(30)
    out = io.StringIO()
    tracecsv.write_trace_csv(out, data, chunk_rows=chunk_rows)
    assert out.getvalue() == by_definition(data)


def test_values_read_back_exactly() -> None:
    data = awkward_trace(30)
    out = io.StringIO()
    tracecsv.write_trace_csv(out, data)
    text = out.getvalue()
    assert ",nan," in text and ",-0.0," in text and ",5e-324," in text
    out.seek(0)
    assert out.readline() == tracecsv.header_line()
    back = np.loadtxt(out, delimiter=",")
    assert back.shape == data.shape
    number = ~np.isnan(data)
    assert np.array_equal(back.view(np.uint64)[number], data.view(np.uint64)[number])  # bits
    assert np.isnan(back[3, 4])


def test_format_rows() -> None:
    assert tracecsv.format_rows(np.empty((0, 3))) == ""
    assert tracecsv.format_rows(np.array([[0.1, -2.0, np.nan], [1e300, 3.0, 0.5]])) == (
        "0.1,-2.0,nan\n1e+300,3.0,0.5\n"
    )
    with pytest.raises(ValueError, match="two-dimensional"):
        tracecsv.format_rows(np.zeros(3))


def test_an_empty_trace_is_its_header() -> None:
    out = io.StringIO()
    tracecsv.write_trace_csv(out, np.empty((0, len(COLUMNS))))
    assert out.getvalue() == tracecsv.header_line()


def test_write_refuses_rows_that_do_not_match_the_header() -> None:
    with pytest.raises(ValueError, match=f"shape \\(n, {len(COLUMNS)}\\)"):
        tracecsv.write_trace_csv(io.StringIO(), np.zeros((4, len(COLUMNS) - 1)))
    with pytest.raises(ValueError, match="chunk_rows"):
        tracecsv.write_trace_csv(io.StringIO(), np.zeros((4, len(COLUMNS))), chunk_rows=0)


def _t_cells(text: str) -> list[str]:
    return [line.split(",", 1)[0] for line in text.split("\n")[1:-1]]


@pytest.mark.parametrize("rate_hz", [1000.0, 333.0])
def test_t_is_k_over_the_rate_without_float_noise(rate_hz: float) -> None:
    """t of tick k is the float nearest k / f, written as its shortest text: at 1 kHz never
    more than 3 decimals (k·0.001 gives 0.009000000000000001 for k = 9, 13, 18, …)."""
    from sim.presets import preset
    from sim.scenario import scenario_from_mapping
    from sim.simulator import Simulator

    values = {**preset("bump-lqr-actuator"), "duration_s": 4.0, "control_rate_hz": rate_hz}
    trace = Simulator(scenario_from_mapping(values)).run()
    out = io.StringIO()
    tracecsv.write_trace_csv(out, trace.data)
    cells = _t_cells(out.getvalue())
    assert len(cells) == trace.data.shape[0] == int(4.0 * rate_hz) + 1
    assert [float(c) for c in cells] == [k / rate_hz for k in range(len(cells))]
    if rate_hz == 1000.0:
        assert all(len(c.partition(".")[2]) <= 3 for c in cells), [
            c for c in cells if len(c.partition(".")[2]) > 3][:5]
        assert cells[9] == "0.009" and cells[300] == "0.3" and cells[-1] == "4.0"
