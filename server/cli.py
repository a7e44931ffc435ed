"""The `quartercar` command line (SPEC 6).

One subcommand per ``_cmd_<name>(args) -> int``, registered in build_parser(); main() is the
single error boundary: a user's mistake (a ParameterError, an argparse usage error, an
unreadable or invalid rig file) ends with exit code 2 and exactly one line on stderr naming
the field and the accepted range, never a traceback.

Heavy modules (scipy, numba, the simulator) are imported only inside the code that needs them
(sim.lqr defers scipy to its first design), so `quartercar modes` answers without loading them.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tomllib
from collections.abc import Callable, Sequence
from typing import IO, Any, NoReturn

import numpy as np

from sim.bode import frequency_response, log_frequencies
from sim.errors import ParameterError
from sim.linear import STATE_NAMES, FloatArray, design_model
from sim.lqr import DEFAULT_WEIGHTS, WEIGHT_SETS, LqrWeights, design_lqr
from sim.modes import modes
from sim.params import RigConfig

PROG = "quartercar"

Handler = Callable[[argparse.Namespace], int]


class UsageError(Exception):
    """A command-line usage error, already formatted as one line."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors become one-line UsageErrors (main prints them)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message}")


# --- shared options and their conversion ------------------------------------------------


def _rig_options() -> _Parser:
    """--rig-file, taken by every command (SPEC 6)."""
    parent = _Parser(add_help=False)
    parent.add_argument(
        "--rig-file",
        metavar="FILE.toml",
        help="override rig parameters: sections [rig], [actuator], [sensors], [limits]",
    )
    return parent


def _lqr_options() -> _Parser:
    """--weights NAME or --q-rattle X --q-tire Y --r-force Z (SPEC 1.5)."""
    parent = _Parser(add_help=False)
    group = parent.add_argument_group("LQR weights (SPEC 1.5)")
    group.add_argument(
        "--weights",
        metavar="NAME",
        help=f"named weight set: {', '.join(WEIGHT_SETS)} (default {DEFAULT_WEIGHTS})",
    )
    # Numbers are taken as text and checked by LqrWeights, so that a bad value gets the same
    # message (field and accepted range) as everywhere else.
    group.add_argument("--q-rattle", metavar="X", help="suspension travel weight [1/s⁴]")
    group.add_argument("--q-tire", metavar="Y", help="tire deflection weight [1/s⁴]")
    group.add_argument("--r-force", metavar="Z", help="actuator force weight [1/kg²]")
    return parent


def _number(text: str) -> int | float | str:
    """The text as an int or float if it reads as one, else unchanged for the validator."""
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    return text


def load_rig_file(path: str | None) -> RigConfig:
    """The rig configuration of a TOML rig file, or the defaults when ``path`` is None."""
    if path is None:
        return RigConfig()
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise ParameterError("rig_file", f"cannot read {path!r}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError("rig_file", f"{path!r} is not valid TOML: {exc}") from exc
    return RigConfig.from_mapping(data)


def _weights(args: argparse.Namespace) -> LqrWeights:
    """--weights NAME, or all three of --q-rattle, --q-tire, --r-force; default ride-moderate."""
    explicit = {
        name: _number(getattr(args, name))
        for name in ("q_rattle", "q_tire", "r_force")
        if getattr(args, name) is not None
    }
    if explicit and args.weights is not None:
        raise ParameterError(
            "weights", "give either --weights NAME or --q-rattle/--q-tire/--r-force, not both"
        )
    if explicit:
        return LqrWeights.from_mapping(explicit)
    return LqrWeights.named(args.weights if args.weights is not None else DEFAULT_WEIGHTS)


def _print_json(document: object) -> None:
    json.dump(document, sys.stdout, indent=2)
    sys.stdout.write("\n")


# --- documents shared with the HTTP API (GET /api/modes, /api/lqr, /api/bode) -------------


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


# --- commands -------------------------------------------------------------------------


def _cmd_modes(args: argparse.Namespace) -> int:
    _print_json(modes_document(load_rig_file(args.rig_file)))
    return 0


def _cmd_lqr(args: argparse.Namespace) -> int:
    _print_json(lqr_document(load_rig_file(args.rig_file), _weights(args)))
    return 0


def _write_csv(out: IO[str], header: list[str], rows: list[list[float]]) -> None:
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)


def _cmd_bode(args: argparse.Namespace) -> int:
    rig = load_rig_file(args.rig_file)
    weights = _weights(args)
    # Text that is not a number goes on to log_frequencies, which refuses it with its range.
    f_min, f_max, points = (_number(t) for t in (args.f_min, args.f_max, args.points))
    freq = log_frequencies(f_min, f_max, points)  # type: ignore[arg-type]
    header, rows = bode_table(rig, weights, freq)
    if args.out == "-":
        _write_csv(sys.stdout, header, rows)
        return 0
    try:
        with open(args.out, "w", newline="", encoding="utf-8") as out:
            _write_csv(out, header, rows)
    except OSError as exc:
        raise ParameterError("out", f"cannot write {args.out!r}: {exc.strerror}") from exc
    return 0


# --- parser and error boundary ------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """The `quartercar` parser; each subcommand sets ``handler`` to its _cmd_ function."""
    parser = _Parser(prog=PROG, description="Quarter-car active-suspension test rig.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    rig, lqr = _rig_options(), _lqr_options()

    def add(name: str, handler: Handler, help_text: str, *parents: _Parser) -> _Parser:
        sub = commands.add_parser(
            name, help=help_text, description=help_text, parents=list(parents)
        )
        sub.set_defaults(handler=handler)
        return sub

    add("modes", _cmd_modes, "natural frequencies and mode shapes (SPEC 1.4), JSON", rig)
    add("lqr", _cmd_lqr, "LQR gain and closed-loop poles (SPEC 1.5), JSON", rig, lqr)
    bode = add("bode", _cmd_bode, "frequency responses to road velocity (SPEC 1.6), CSV", rig, lqr)
    bode.add_argument("--f-min", default="0.1", metavar="HZ", help="lowest frequency (0.1)")
    bode.add_argument("--f-max", default="100", metavar="HZ", help="highest frequency (100)")
    bode.add_argument("--points", default="500", metavar="N", help="log-spaced points (500)")
    bode.add_argument("--out", required=True, metavar="FILE.csv", help="CSV file, - for stdout")
    return parser


def _one_line(message: str) -> str:
    return " ".join(message.split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; 0 on success, 2 with one stderr line on a user's mistake."""
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help: argparse has printed it
            return exc.code if isinstance(exc.code, int) else 0
        handler: Handler = args.handler
        return handler(args)
    except UsageError as exc:
        print(_one_line(str(exc)), file=sys.stderr)
    except ParameterError as exc:
        print(_one_line(f"{PROG}: error: {exc}"), file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
