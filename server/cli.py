"""The `quartercar` command line (README, Commands).

One subcommand per ``_cmd_<name>(args) -> int``, registered in build_parser(); main() is the
single error boundary: a user's mistake (a ParameterError, an argparse usage error, an
unreadable or invalid rig, scenario or sweep file) ends with exit code 2 and exactly one line
on stderr naming the field and the accepted range, never a traceback. A test whose state
diverges (DivergenceError) ends with exit code 1 and one line saying when and why.

Heavy modules (scipy, numba, the simulator) are imported only inside the code that needs them
(sim.lqr defers scipy to its first design), so `quartercar modes` answers without loading them.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import stat
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import IO, Any, NoReturn

from server.analysis import bode_table, lqr_document, modes_document
from sim import validate
from sim.bode import log_frequencies
from sim.errors import DivergenceError, ParameterError
from sim.linear import FloatArray
from sim.lqr import DEFAULT_WEIGHTS, WEIGHT_SETS, LqrWeights
from sim.userinput import load_rig_file, number_or_text

PROG = "quartercar"
MAX_WORKERS = 256
"""The bound sim.batch.run_batch puts on workers; checked here before any file is touched."""
CSV_CHUNK_ROWS = 8192
"""Trace rows formatted at a time: a long run's CSV never sits in memory as text."""

Handler = Callable[[argparse.Namespace], int]


class UsageError(Exception):
    """A command-line usage error, already formatted as one line."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors become one-line UsageErrors (main prints them)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message}")


# --- shared options and their conversion ------------------------------------------------


def _rig_options() -> _Parser:
    """--rig-file, taken by every command (README, Commands)."""
    parent = _Parser(add_help=False)
    parent.add_argument(
        "--rig-file",
        metavar="FILE.toml",
        help="override rig parameters: sections [rig], [actuator], [sensors], [limits]",
    )
    return parent


def _lqr_options() -> _Parser:
    """--weights NAME or --q-rattle X --q-tire Y --r-force Z (docs/physics.md §6)."""
    parent = _Parser(add_help=False)
    group = parent.add_argument_group("LQR weights (docs/physics.md §6)")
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


def load_json_file(path: str, field: str) -> Any:
    """The parsed JSON document of a scenario or sweep file; errors name the file and place."""
    try:
        with open(path, "rb") as f:
            text = f.read()
    except OSError as exc:
        raise ParameterError(field, f"cannot read {path!r}: {exc.strerror or exc}") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(
            field, f"{path!r} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from exc
    except UnicodeDecodeError as exc:
        raise ParameterError(field, f"{path!r} is not UTF-8 text: {exc.reason}") from exc
    except RecursionError as exc:
        raise ParameterError(field, f"{path!r} is nested too deeply") from exc


def _weights(args: argparse.Namespace) -> LqrWeights:
    """--weights NAME, or all three of --q-rattle, --q-tire, --r-force; default ride-moderate."""
    explicit = {
        name: number_or_text(getattr(args, name))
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


# --- commands -------------------------------------------------------------------------


def _cmd_modes(args: argparse.Namespace) -> int:
    _print_json(modes_document(load_rig_file(args.rig_file)))
    return 0


def _cmd_lqr(args: argparse.Namespace) -> int:
    _print_json(lqr_document(load_rig_file(args.rig_file), _weights(args)))
    return 0


def _write_csv(out: IO[str], header: list[str], rows: Sequence[Sequence[object]]) -> None:
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)


def _cmd_bode(args: argparse.Namespace) -> int:
    rig = load_rig_file(args.rig_file)
    weights = _weights(args)
    # Text that is not a number goes on to log_frequencies, which refuses it with its range.
    f_min, f_max, points = (number_or_text(t) for t in (args.f_min, args.f_max, args.points))
    freq = log_frequencies(f_min, f_max, points)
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


@contextlib.contextmanager
def _output_file(path: str) -> Iterator[IO[str]]:
    """``path`` opened for writing text; removed again if the block fails (no partial CSV).

    Only a regular file is removed: ``--out /dev/null`` stays. Errors while opening or
    writing become ParameterErrors of ``out``.
    """
    try:
        out = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise ParameterError("out", f"cannot write {path!r}: {exc.strerror or exc}") from exc
    regular = stat.S_ISREG(os.fstat(out.fileno()).st_mode)
    try:
        with out:
            yield out
    except BaseException as exc:
        if regular:
            with contextlib.suppress(OSError):
                os.remove(path)
        if isinstance(exc, OSError):
            raise ParameterError("out", f"cannot write {path!r}: {exc.strerror or exc}") from exc
        raise


def write_trace_csv(out: IO[str], data: FloatArray) -> None:
    """The trace in the one CSV format of server/tracecsv.py (docs/physics.md §17), which the
    server's CSV download also writes; rows formatted CSV_CHUNK_ROWS at a time."""
    from server import tracecsv

    tracecsv.write_trace_csv(out, data, chunk_rows=CSV_CHUNK_ROWS)


def _scenario_mapping(args: argparse.Namespace) -> Any:
    from sim.presets import preset

    if args.preset is not None:
        return preset(args.preset)
    return load_json_file(args.scenario, "scenario_file")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from sim.scenario import scenario_from_mapping
    from sim.simulator import simulate

    if args.out == "-":
        raise ParameterError("out", "must be a file name: stdout carries the metrics")
    rig = load_rig_file(args.rig_file)
    scenario = scenario_from_mapping(_scenario_mapping(args))
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(_output_file(args.out)) if args.out is not None else None
        trace, metrics = simulate(scenario, rig)  # DivergenceError: exit 1, file removed
        if out is not None:
            write_trace_csv(out, trace.data)
    document: dict[str, Any] = {"status": trace.status, **metrics}
    if trace.trip is not None:
        document["trip"] = trace.trip
        print(
            f"{PROG}: warning: tripped at t = {trace.trip['t']:.4f} s "
            f"(tick {trace.trip['index']}): {trace.trip['reason']}",
            file=sys.stderr,
        )
    _print_json(document)
    return 0


def _cmd_presets(args: argparse.Namespace) -> int:
    from sim.presets import presets

    load_rig_file(args.rig_file)  # presets do not depend on the rig; a bad file is still refused
    _print_json(presets())
    return 0


def _cell(value: object) -> object:
    """A varied value as a CSV cell: text as is, anything else as its JSON (floats exact)."""
    return value if isinstance(value, str) else json.dumps(value)


def sweep_table(
    paths: Sequence[str], combinations: Sequence[Sequence[Any]], results: Sequence[dict[str, Any]]
) -> tuple[list[str], list[list[object]]]:
    """Header and rows: the varied paths, status, every metric seen (first-seen order), error.

    A test without some metric (a diverged one has none) gets an empty cell there.
    """
    metrics = list(dict.fromkeys(k for r in results for k in r if k not in ("status", "error")))
    header = [*paths, "status", *metrics, "error"]
    rows = [
        [*map(_cell, combo), r["status"], *(r.get(m, "") for m in metrics), r.get("error", "")]
        for combo, r in zip(combinations, results, strict=True)
    ]
    return header, rows


def _cmd_sweep(args: argparse.Namespace) -> int:
    from sim.batch import run_batch, sweep_from_mapping

    rig = load_rig_file(args.rig_file)
    workers = None
    if args.workers is not None:
        workers = validate.integer("workers", number_or_text(args.workers), 1, MAX_WORKERS)
    sweep = sweep_from_mapping(load_json_file(args.sweep, "sweep_file"))
    with contextlib.ExitStack() as stack:
        out = sys.stdout if args.out == "-" else stack.enter_context(_output_file(args.out))
        start = time.perf_counter()
        results = run_batch(sweep.scenarios, rig, workers)
        elapsed = time.perf_counter() - start
        header, rows = sweep_table(sweep.paths, sweep.combinations, results)
        _write_csv(out, header, rows)
    diverged = sum(r["status"] == "diverged" for r in results)
    tripped = sum(r["status"] == "tripped" for r in results)
    print(
        f"{PROG}: sweep: {len(results)} tests in {elapsed:.2f} s, {diverged + tripped} failed "
        f"({diverged} diverged, {tripped} tripped)",
        file=sys.stderr,
    )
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

    add("modes", _cmd_modes, "natural frequencies and mode shapes (docs/physics.md §5), JSON", rig)
    add("lqr", _cmd_lqr, "LQR gain and closed-loop poles (docs/physics.md §6), JSON", rig, lqr)
    bode = add("bode", _cmd_bode,
               "frequency responses to road velocity (docs/physics.md §7), CSV", rig, lqr)
    bode.add_argument("--f-min", default="0.1", metavar="HZ", help="lowest frequency (0.1)")
    bode.add_argument("--f-max", default="100", metavar="HZ", help="highest frequency (100)")
    bode.add_argument("--points", default="500", metavar="N", help="log-spaced points (500)")
    bode.add_argument("--out", required=True, metavar="FILE.csv", help="CSV file, - for stdout")

    simulate = add("simulate", _cmd_simulate,
                   "run one test as fast as it can (docs/physics.md §15, §17)", rig)
    source = simulate.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "scenario", nargs="?", metavar="SCENARIO.json", help="a test as JSON (docs/physics.md §15)"
    )
    source.add_argument("--preset", metavar="NAME", help="a named test (quartercar presets)")
    simulate.add_argument("--out", metavar="FILE.csv",
                          help="write the trace (docs/physics.md §17) as CSV")
    add("presets", _cmd_presets, "the named tests, JSON list of {name, description, scenario}", rig)
    sweep = add("sweep", _cmd_sweep, "many tests: a base scenario and the fields to vary, CSV", rig)
    sweep.add_argument(
        "sweep",
        metavar="SWEEP.json",
        help='{"base": {...}, "vary": {"road.frequency_hz": {"from": 0.5, '
        '"to": 30, "points": 100}}}',
    )
    sweep.add_argument("--workers", metavar="N", help="threads (default: one per core)")
    sweep.add_argument("--out", required=True, metavar="FILE.csv", help="CSV file, - for stdout")

    from server.servecmd import cmd_serve

    serve = add("serve", cmd_serve, "the dashboard and API (docs/api.md, "
                "docs/stream-protocol.md) in one worker process")
    serve.add_argument("--host", help="address to bind (127.0.0.1; another needs --token)")
    serve.add_argument("--port", help="TCP port (8000)")
    serve.add_argument("--data", metavar="DIR", help="data folder for the run store (./data)")
    serve.add_argument("--rig", help="sim (the simulator, default) or udp://HOST:PORT (a rig "
                       "agent: quartercar agent)")
    serve.add_argument("--rig-file", metavar="FILE.toml", help="rig parameters to override")
    serve.add_argument("--rig-key", metavar="FILE", help="the rig key shared with the agent "
                       "(or QUARTERCAR_RIG_KEY_FILE; default: $XDG_CONFIG_HOME/quartercar/"
                       "rig.key or ~/.config/quartercar/rig.key, made on first use)")
    serve.add_argument("--token", help="operator token (or QUARTERCAR_TOKEN)")
    serve.add_argument("--allowed-host", action="append", metavar="NAME",
                       help="a Host name to answer besides the loopback names and the bound "
                       "address (repeatable; or QUARTERCAR_ALLOWED_HOSTS=a,b)")
    serve.add_argument("--allowed-origin", action="append", metavar="ORIGIN",
                       help="an origin (https://HOST[:PORT]) whose pages may change state "
                       "besides the server's own (repeatable; or QUARTERCAR_ALLOWED_ORIGINS)")

    from agent.cli import add_agent_parser  # the one import of the agent: its subcommand

    add_agent_parser(add)
    return parser


def _one_line(message: str) -> str:
    return " ".join(message.split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; 0 on success, 2 on a user's mistake, 1 on a diverged test.

    Both failures print exactly one line on stderr.
    """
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
    except DivergenceError as exc:
        print(_one_line(f"{PROG}: error: {exc}"), file=sys.stderr)
        return 1
    except BrokenPipeError:  # `quartercar … --out - | head`: the reader left; not an error
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
