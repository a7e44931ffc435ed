"""`quartercar simulate`, `presets`, `sweep` (docs/cli.md) and their errors."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server import cli
from server.cli import main
from sim.params import RigConfig
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, simulate

FIRST_COLUMNS = [  # the trace's first 18 columns, in their order (docs/physics.md §17)
    "t", "zr", "zs", "zu", "vs", "vu", "zsusp", "zt", "acc_s", "acc_u", "f_cmd", "f_act",
    "f_meas", "v_coil", "i_coil", "duty", "zsusp_ref", "f_tire",
]  # fmt: skip
SINE = {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 3.0, "start_s": 0.0}
DIVERGING = {"name": "runaway", "controller": {"kind": "lqr", "K": [5000, 0, 0, 0]}}
LOOSE_LIMITS = "[limits]\nforce_limit_N = 1e5\nsuspension_travel_limit_m = 1.0\n"


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def write_json(path: Path, document: object) -> str:
    path.write_text(json.dumps(document))
    return str(path)


def read_trace(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as f:
        header = f.readline().rstrip("\n").split(",")
        return header, np.loadtxt(f, delimiter=",", ndmin=2)


def test_simulate_a_preset_gives_the_simulators_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_file = tmp_path / "bump.csv"
    code, out, err = run(["simulate", "--preset", "bump-passive", "--out", str(out_file)], capsys)
    assert (code, err) == (0, "")
    doc = json.loads(out)
    assert doc.pop("status") == "finished" and "trip" not in doc
    assert doc["rms_acc_s"] > 0

    scenario = scenario_from_mapping(preset("bump-passive"))
    trace, metrics = simulate(scenario)
    assert doc == metrics  # JSON floats read back exactly

    lines = out_file.read_text().splitlines()
    assert len(lines) == scenario.ticks + 1 == 3002
    assert lines[0] == ",".join(COLUMNS)
    assert lines[0].split(",")[: len(FIRST_COLUMNS)] == FIRST_COLUMNS
    assert lines[1].split(",")[COLUMNS.index("zsusp_ref")] == "nan"  # unused reference
    _, data = read_trace(out_file)
    assert data.shape == trace.data.shape
    assert np.array_equal(data, trace.data, equal_nan=True)


def test_simulate_a_scenario_file_with_a_rig_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario_doc = {
        "name": "sine-lqr",
        "road": SINE,
        "controller": {"kind": "lqr", "weights": "ride-heavy"},
        "duration_s": 0.5,
        "control_rate_hz": 500,
    }
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text("[rig]\nsprung_mass_kg = 9.0\n")
    out_file = tmp_path / "trace.csv"
    argv = ["simulate", write_json(tmp_path / "s.json", scenario_doc), "--out", str(out_file)]
    code, out, err = run([*argv, "--rig-file", str(rig_file)], capsys)
    assert (code, err) == (0, "")

    rig = RigConfig.from_mapping({"rig": {"sprung_mass_kg": 9.0}})
    trace, metrics = simulate(scenario_from_mapping(scenario_doc), rig)
    assert json.loads(out) == {"status": "finished", **metrics}
    _, data = read_trace(out_file)
    assert len(data) == 251
    assert np.array_equal(data, trace.data, equal_nan=True)
    # the rig file acted: the default rig gives other numbers
    assert not np.array_equal(data, simulate(scenario_from_mapping(scenario_doc))[0].data)


def test_simulate_without_out_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    scenario = write_json(tmp_path / "s.json", {"road": SINE, "duration_s": 0.2})
    code, out, err = run(["simulate", scenario], capsys)
    assert (code, err) == (0, "")
    assert json.loads(out)["status"] == "finished"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


def test_a_tripped_run_reports_the_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the default 37.5 mm travel limit stops the runaway gain before it diverges
    out_file = tmp_path / "trip.csv"
    scenario = write_json(tmp_path / "s.json", DIVERGING)
    code, out, err = run(["simulate", scenario, "--out", str(out_file)], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["status"] == "tripped"
    trip = doc["trip"]
    assert trip["limit"] == "suspension_travel_limit_m" and abs(trip["value"]) > trip["bound"]
    assert "limits.suspension_travel_limit_m" in trip["reason"]
    assert err.count("\n") == 1 and "tripped at t = " in err
    _, data = read_trace(out_file)
    assert len(data) == trip["index"] + 1  # the trace ends at the tripping tick


def test_presets_lists_the_thesis_tests(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["presets"], capsys)
    assert (code, err) == (0, "")
    listed = json.loads(out)
    names = [p["name"] for p in listed]
    for road in ("bump", "sine-15hz", "sine-0.5hz"):
        for variant in ("passive", "lqr", "lqr-actuator"):
            assert f"{road}-{variant}" in names
    for name in (
        "open-loop-0.1hz",
        "open-loop-5hz",
        "position-step",
        "position-sine-0.16hz",
        "position-sine-1hz",
        "position-sine-5hz",
        "force-sine-0.5hz",
        "force-sine-0.5hz-filtered",
        "force-track-bump-lqr",
    ):
        assert name in names
    for entry in listed:
        assert set(entry) == {"name", "description", "scenario"}
        assert entry["description"]
        assert scenario_from_mapping(entry["scenario"]).name == entry["name"]


def sweep_document(vary: dict[str, Any], base: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"base": base or {"road": SINE, "duration_s": 0.3}, "vary": vary}


def test_sweep_rows_and_workers_give_identical_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    vary = {"road.frequency_hz": {"from": 1, "to": 5, "points": 3}}
    sweep = write_json(tmp_path / "sweep.json", sweep_document(vary))
    files = []
    for workers in ("1", "2"):
        out_file = tmp_path / f"sweep-{workers}.csv"
        code, out, err = run(["sweep", sweep, "--workers", workers, "--out", str(out_file)], capsys)
        assert (code, out) == (0, "")
        assert err.count("\n") == 1
        assert "3 tests" in err and "0 failed" in err
        files.append(out_file.read_bytes())
    assert files[0] == files[1]

    lines = files[0].decode().splitlines()
    header = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    assert len(rows) == 3
    assert header[:2] == ["road.frequency_hz", "status"] and header[-1] == "error"
    assert [float(r[0]) for r in rows] == [1.0, 3.0, 5.0]
    assert all(r[1] == "finished" and r[-1] == "" for r in rows)
    # the metric columns are those of the simulator, in its order, with its numbers
    scenario = scenario_from_mapping({"road": dict(SINE, frequency_hz=5.0), "duration_s": 0.3})
    _, metrics = simulate(scenario)
    assert header[2:-1] == list(metrics)
    assert [float(v) for v in rows[2][2:-1]] == list(metrics.values())


def test_sweep_records_a_diverged_test(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(LOOSE_LIMITS)
    base = {"controller": {"kind": "lqr", "K": [0, 0, 0, 0]}, "duration_s": 1.0}
    vary = {"controller.K": [[0, 0, 0, 0], [5000, 0, 0, 0]]}
    sweep = write_json(tmp_path / "sweep.json", sweep_document(vary, base))
    out_file = tmp_path / "sweep.csv"
    argv = ["sweep", sweep, "--out", str(out_file), "--rig-file", str(rig_file)]
    code, _, err = run(argv, capsys)
    assert code == 0
    assert "2 tests" in err and "1 failed (1 diverged, 0 tripped)" in err
    header, *rows = list(csv.reader(out_file.read_text().splitlines()))
    assert header[:2] == ["controller.K", "status"]
    assert [r[:2] for r in rows] == [["[0, 0, 0, 0]", "finished"], ["[5000, 0, 0, 0]", "diverged"]]
    assert rows[0][-1] == "" and "rms_acc_s" in header
    assert set(rows[1][2:-1]) == {""}  # a diverged test has no metrics
    assert rows[1][-1].startswith("simulation diverged at t = ")


def test_trace_csv_is_exact_across_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "CSV_CHUNK_ROWS", 7)
    rng = np.random.default_rng(1)
    data = rng.standard_normal((30, len(COLUMNS))) * 10.0 ** rng.integers(-300, 300, (30, 1))
    data[3, 4], data[9, 0], data[20, 2], data[29, 5] = np.nan, np.inf, -0.0, 5e-324
    out = io.StringIO()
    cli.write_trace_csv(out, data)
    out.seek(0)
    assert out.readline() == ",".join(COLUMNS) + "\n"
    back = np.loadtxt(out, delimiter=",")
    assert back.shape == data.shape
    assert np.array_equal(back, data, equal_nan=True)
    assert np.signbit(back[20, 2])


BAD_SCENARIO = '{\n  "road": {"kind": "bump",\n  }\n}\n'


@pytest.mark.parametrize(
    ("files", "argv", "expected"),
    [
        (
            {"s.json": json.dumps({"road": {"kind": "bump", "speed_mps": 0}})},
            ["simulate", "s.json"],
            "road.speed_mps: must be > 0",
        ),
        ({"s.json": '{"duration_s": -1}'}, ["simulate", "s.json"], "duration_s: must be > 0"),
        (
            {"s.json": '{"road": {"kind": "pothole"}}'},
            ["simulate", "s.json"],
            "road.kind: must be one of bump, sine",
        ),
        (
            {"rig.toml": '[rig]\nsprung_mass_kg = "heavy"\n'},
            ["simulate", "--preset", "bump-passive", "--rig-file", "rig.toml"],
            "rig.sprung_mass_kg: must be a number (> 0 and <= 10000), got 'heavy'",
        ),
        (
            {"rig.toml": '[rig]\nsprung_mass_kg = "heavy"\n'},
            ["presets", "--rig-file", "rig.toml"],
            "rig.sprung_mass_kg: must be a number",
        ),
        ({}, ["simulate", "--preset", "bump-active"], "preset: must be one of bump-passive"),
        ({}, ["simulate", "missing.json"], "scenario_file: cannot read 'missing.json'"),
        ({"s.json": BAD_SCENARIO}, ["simulate", "s.json"], "not valid JSON: Expecting property"),
        ({"s.json": BAD_SCENARIO}, ["simulate", "s.json"], "at line 3 column 3"),
        ({"s.json": "[1, 2]"}, ["simulate", "s.json"], "scenario: must be an object"),
        (
            {"s.json": "{}"},
            ["simulate", "s.json", "--preset", "bump-passive"],
            "argument --preset: not allowed with argument SCENARIO.json",
        ),
        ({}, ["simulate"], "one of the arguments SCENARIO.json --preset is required"),
        ({}, ["simulate", "--preset", "bump-passive", "--out", "-"], "out: must be a file name"),
        (
            {"w.json": json.dumps(sweep_document({"road.frequency_hz": [1, 2]}))},
            ["sweep", "w.json", "--workers", "0", "--out", "out.csv"],
            "workers: must be an integer from 1 to 256, got 0",
        ),
        (
            {"w.json": json.dumps(sweep_document({"road.frequency_hz": [1, 2]}))},
            ["sweep", "w.json", "--workers", "two", "--out", "out.csv"],
            "workers: must be an integer from 1 to 256, got 'two'",
        ),
        ({"w.json": "{"}, ["sweep", "w.json", "--out", "out.csv"], "sweep_file: 'w.json' is not"),
        (
            {"w.json": json.dumps(sweep_document({"road.frequency_hz": [1, -2]}))},
            ["sweep", "w.json", "--out", "out.csv"],
            "road.frequency_hz: must be > 0",
        ),
        ({}, ["sweep", "w.json"], "the following arguments are required: --out"),
    ],
)
def test_bad_input_gives_one_line_exit_2_and_keeps_files(
    files: dict[str, str],
    argv: list[str],
    expected: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "out.csv").write_text("an earlier result\n")
    if argv[0] == "simulate" and "--out" not in argv:
        argv = [*argv, "--out", "out.csv"]
    code, out, err = run(argv, capsys)
    assert (code, out) == (2, "")
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("quartercar") and "Traceback" not in err
    assert expected in lines[0]
    assert (tmp_path / "out.csv").read_text() == "an earlier result\n"  # nothing was touched


def test_a_diverging_test_exits_1_and_leaves_no_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(LOOSE_LIMITS)
    out_file = tmp_path / "runaway.csv"
    scenario = write_json(tmp_path / "s.json", DIVERGING)
    argv = ["simulate", scenario, "--rig-file", str(rig_file), "--out", str(out_file)]
    code, out, err = run(argv, capsys)
    assert (code, out) == (1, "")
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("quartercar: error: simulation diverged at t = ")
    assert " s (tick " in lines[0] and "): " in lines[0]
    assert not out_file.exists()


def test_simulate_runs_as_a_program() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "server.cli", "simulate", "--preset", "bump-passive"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert result.returncode == 0, result.stderr
    doc = json.loads(result.stdout)
    assert doc["status"] == "finished" and doc["rms_acc_s"] > 0


@pytest.mark.parametrize(("argv", "field"), [
    (["serve", "--host", "0.0.0.0"], "refusing to bind 0.0.0.0"),
    (["serve", "--port", "99999"], "port:"),
    (["serve", "--port", "http"], "port:"),
    (["serve", "--rig", "udp://127.0.0.1"], "rig: must be 'sim' or udp://HOST:PORT"),
    (["serve", "--rig", "udp://127.0.0.1:70000"], "rig: the port of"),
    (["serve", "--rig", "tcp://127.0.0.1:9100"], "rig: must be 'sim' or udp://HOST:PORT"),
    (["serve", "--token", "short"], "token:"),
])
def test_serve_refuses_unsafe_or_bad_settings_in_one_line(
        argv: list[str], field: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert field in err
