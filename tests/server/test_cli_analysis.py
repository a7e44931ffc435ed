"""`quartercar modes`, `lqr`, `bode` (docs/cli.md) and the CLI's error boundary."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from sim.bode import frequency_response
from sim.linear import design_model
from sim.lqr import LqrWeights, design_lqr
from sim.params import Mechanics


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_modes(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["modes"], capsys)
    assert (code, err) == (0, "")
    doc = json.loads(out)
    assert [round(w, 3) for w in doc["natural_frequencies_rad_s"]] == [12.346, 87.877]
    assert [round(f, 3) for f in doc["natural_frequencies_hz"]] == [1.965, 13.986]
    shapes = doc["mode_shapes"]  # one [zs, zu] per mode
    assert len(shapes) == 2 and all(len(s) == 2 for s in shapes)
    ms, mu = 7.088, 2.305
    for shape in shapes:  # mass-normalised: φᵀ·M·φ = 1
        assert ms * shape[0] ** 2 + mu * shape[1] ** 2 == pytest.approx(1.0, rel=1e-12)
    assert shapes[0][0] > 0 and shapes[1][1] < 0  # body bounce in phase, wheel hop against


def test_modes_with_a_rig_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("[rig]\nsprung_mass_kg = 28.352\nunsprung_mass_kg = 9.22\n")
    code, out, _ = run(["modes", "--rig-file", str(rig)], capsys)
    assert code == 0
    # four times the masses: every frequency halves
    w = json.loads(out)["natural_frequencies_rad_s"]
    assert w == pytest.approx([12.346052677 / 2, 87.877466364 / 2], rel=1e-9)


@pytest.mark.parametrize(
    "options",
    [
        [],
        ["--weights", "ride-heavy"],
        ["--weights", "road-holding"],
        ["--q-rattle", "10", "--q-tire", "1e3", "--r-force", "0.01"],
    ],
)
def test_lqr(options: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["lqr", *options], capsys)
    assert (code, err) == (0, "")
    doc = json.loads(out)
    assert doc["state"] == ["zsusp", "vs", "zt", "vu"]
    assert len(doc["K"]) == 4
    poles = doc["closed_loop_poles"]
    assert len(poles) == 4 and all(len(p) == 2 for p in poles)
    assert all(re < 0 for re, _ in poles)
    assert sum(im for _, im in poles) == pytest.approx(0.0, abs=1e-9)  # conjugate pairs


def test_lqr_default_is_ride_moderate(capsys: pytest.CaptureFixture[str]) -> None:
    _, default, _ = run(["lqr"], capsys)
    _, named, _ = run(["lqr", "--weights", "ride-moderate"], capsys)
    _, explicit, _ = run(
        ["lqr", "--q-rattle", "1e4", "--q-tire", "1e5", "--r-force", "1e-4"], capsys
    )
    assert json.loads(default) == json.loads(named) == json.loads(explicit)
    assert json.loads(default)["weights"] == {"q_rattle": 1e4, "q_tire": 1e5, "r_force": 1e-4}


def test_bode_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_file = tmp_path / "bode.csv"
    code, out, err = run(
        ["bode", "--f-min", "0.5", "--f-max", "50", "--points", "7", "--out", str(out_file)],
        capsys,
    )
    assert (code, out, err) == (0, "", "")
    with out_file.open(newline="") as f:
        rows = list(csv.reader(f))
    names = [f"{loop}_{h}" for loop in ("passive", "active") for h in ("H_A", "H_RS", "H_TD")]
    assert rows[0] == ["freq_hz", *names, *(f"{n}_deg" for n in names)]
    assert len(rows) == 1 + 7
    table = [[float(v) for v in row] for row in rows[1:]]
    assert table[0][0] == pytest.approx(0.5) and table[-1][0] == pytest.approx(50.0)
    # the columns hold |H| and arg(H) in degrees of sim.bode's responses, in the header's order
    model = design_model(Mechanics())
    K = design_lqr(model, LqrWeights.named("ride-moderate")).K
    response = frequency_response(model, K, [row[0] for row in table])
    for i, name in enumerate(names):
        h = getattr(response, name)
        assert [row[1 + i] for row in table] == pytest.approx(np.abs(h), rel=1e-12)
        assert [row[7 + i] for row in table] == pytest.approx(np.angle(h, deg=True), abs=1e-9)


def test_bode_to_stdout_has_the_default_range(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["bode", "--points", "3", "--out", "-"], capsys)
    assert code == 0
    lines = out.splitlines()
    assert len(lines) == 4
    assert [float(line.split(",")[0]) for line in lines[1:]] == pytest.approx([0.1, 10**0.5, 100])


def one_error_line(code: int, out: str, err: str) -> str:
    assert code == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (
            ["bode", "--points", "0", "--out", "-"],
            "points: must be an integer from 2 to 100000, got 0",
        ),
        (
            ["lqr", "--q-rattle", "abc", "--q-tire", "1", "--r-force", "1"],
            "q_rattle: must be a number (>= 0 and <= 1e+09), got 'abc'",
        ),
        (
            ["lqr", "--weights", "comfy"],
            "weights: must be one of ride-heavy, ride-moderate, road-holding",
        ),
        (
            ["lqr", "--q-rattle", "1", "--q-tire", "1", "--r-force", "0"],
            "r_force: must be > 0 and <= 1000, got 0",
        ),
        (["lqr", "--q-rattle", "1"], "q_tire: is required"),
        (["lqr", "--weights", "ride-heavy", "--q-tire", "1"], "weights: give either"),
        (
            ["bode", "--f-min", "20", "--f-max", "10", "--out", "-"],
            "f_max_hz: must be > 20 and <= 10000, got 10",
        ),
        (["modes", "--rig-file", "no-such-rig.toml"], "rig_file: cannot read 'no-such-rig.toml'"),
        (["bode"], "the following arguments are required: --out"),
        (["simulate-everything"], "invalid choice: 'simulate-everything'"),
        ([], "the following arguments are required: COMMAND"),
        (["modes", "--frobnicate"], "unrecognized arguments: --frobnicate"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    line = one_error_line(*run(argv, capsys))
    assert line.startswith("quartercar")
    assert expected in line


def test_rig_file_with_a_string_for_a_number(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text('[rig]\nsprung_mass_kg = "heavy"\n')
    line = one_error_line(*run(["lqr", "--rig-file", str(rig)], capsys))
    assert "rig.sprung_mass_kg: must be a number (> 0 and <= 10000), got 'heavy'" in line


def test_rig_file_that_is_not_toml(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("[rig\nsprung_mass_kg = 7\n")
    line = one_error_line(*run(["modes", "--rig-file", str(rig)], capsys))
    assert "rig_file: " in line and "is not valid TOML" in line


def test_unwritable_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "missing-dir" / "bode.csv"
    line = one_error_line(*run(["bode", "--points", "2", "--out", str(target)], capsys))
    assert "out: cannot write" in line


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["bode", "--help"], capsys)
    assert code == 0
    assert "--q-rattle" in out and "ride-moderate" in out


def test_module_runs_as_a_program() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "server.cli", "modes"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["natural_frequencies_rad_s"][0] == pytest.approx(
        12.346, abs=5e-4
    )
