"""`quartercar agent`: a rig agent speaking qcr2 on UDP (docs/agents.md).

    quartercar agent (--virtual | --sysfs BOARD.toml) [--host 127.0.0.1] [--port 9100]
                     [--key FILE] [--max-watchdog-ms 100]
                     [--rig-file FILE.toml] [--seed 0] [--no-truth]
                     [--drop F] [--delay-ms M] [--stall-after S --stall-ms M]

server.cli registers it (add_agent_parser) and is its error boundary: a bad option, an
unreadable file or a port in use ends with exit code 2 and one line naming the option and
the accepted range. The options and files are checked first, then the rig key is read (or
made at its default place on first use: wire.rigkey), then the backend is built, and the
backend before the port is bound.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from agent.backend import Backend
from agent.faults import Faults
from agent.loop import MAX_WATCHDOG_MS, run_agent
from sim import validate
from sim.errors import ParameterError
from sim.userinput import load_rig_file, number_or_text
from wire import rigkey

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 9100

AddCommand = Callable[..., argparse.ArgumentParser]
"""server.cli's add(name, handler, help, *parents) -> the subcommand's parser."""


def add_agent_parser(add: AddCommand) -> argparse.ArgumentParser:
    """Register `agent` through server.cli.build_parser's ``add``; its parser."""
    agent = add("agent", cmd_agent, "a rig agent: qcr2 commands in over UDP, ADC counts out")
    backend = agent.add_mutually_exclusive_group(required=True)
    backend.add_argument("--virtual", action="store_true",
                         help="the simulated rig (sim.virtualrig) in real time")
    backend.add_argument("--sysfs", metavar="BOARD.toml",
                         help="a board's PWM, GPIO and ADC through Linux sysfs "
                         "(docs/board-agent.md)")
    agent.add_argument("--host", default=DEFAULT_HOST,
                       help=f"address to listen on ({DEFAULT_HOST})")
    agent.add_argument("--port", default=str(DEFAULT_PORT),
                       help=f"UDP port, 1-65535 ({DEFAULT_PORT})")
    agent.add_argument("--key", metavar="FILE",
                       help="the rig key shared with the server (default: "
                       "$XDG_CONFIG_HOME/quartercar/rig.key or ~/.config/quartercar/rig.key, "
                       "made on first use)")
    agent.add_argument("--max-watchdog-ms", default=str(MAX_WATCHDOG_MS), metavar="MS",
                       help="the longest watchdog a command may set, 1-1000: a command "
                       f"asking for more gets this ({MAX_WATCHDOG_MS})")
    agent.add_argument("--rig-file", metavar="FILE.toml",
                       help="virtual rig parameters: sections [rig], [actuator], [sensors], "
                       "[limits]")
    agent.add_argument("--seed", default="0",
                       help="seed of the sensor noise and of --drop, 0 to 2^63 - 1 (0)")
    agent.add_argument("--no-truth", action="store_true",
                       help="the virtual agent sends no simulation truth in its samples")
    agent.add_argument("--normal-priority", action="store_true",
                       help="do not ask for real-time scheduling (SCHED_FIFO, where "
                       "permitted, is the default: a late agent leaves ticks without data)")
    faults = agent.add_argument_group("fault injection (testing a server against a bad link)")
    faults.add_argument("--drop", default="0", metavar="F",
                        help="fraction of datagrams lost each way, in [0, 1) (0)")
    faults.add_argument("--delay-ms", default="0", metavar="M",
                        help="every outgoing datagram leaves M ms late, 0-1000 (0)")
    faults.add_argument("--stall-after", metavar="S",
                        help="freeze once, S seconds after the first valid command")
    faults.add_argument("--stall-ms", metavar="M", help="for M ms, > 0 and <= 10000")
    return agent


def faults_of(args: argparse.Namespace) -> Faults:
    """The fault injection the options ask for (validated: ParameterError on a bad one)."""
    return Faults(drop=number_or_text(args.drop), delay_ms=number_or_text(args.delay_ms),
                  stall_after_s=number_or_text(args.stall_after),
                  stall_ms=number_or_text(args.stall_ms), seed=number_or_text(args.seed))


def _backend(args: argparse.Namespace, seed: int) -> Callable[[], Backend]:
    """Its files read and checked now; the returned call builds the backend."""
    if args.sysfs is not None:
        if args.rig_file is not None:
            raise ParameterError("rig_file", "applies to --virtual only (a board's channels "
                                 "and limits are in its BOARD.toml)")
        from agent.sysfs import SysfsBackend, load_board

        board = load_board(args.sysfs)
        return lambda: SysfsBackend(board)
    from agent.virtual import VirtualBackend

    rig = load_rig_file(args.rig_file)
    return lambda: VirtualBackend(rig, seed=seed, truth=not args.no_truth)


def cmd_agent(args: argparse.Namespace) -> int:
    """Check the options, build the backend, serve until SIGTERM or SIGINT (exit 0)."""
    port = validate.integer("port", number_or_text(args.port), 1, 65535)
    max_watchdog_ms = validate.integer("max_watchdog_ms", number_or_text(args.max_watchdog_ms),
                                       1, 1000)
    faults = faults_of(args)
    build = _backend(args, faults.seed)
    try:
        key = rigkey.load(args.key, on_create=lambda path: print(
            f"quartercar: made a new rig key in {path} (copy it to the server's machine "
            "if the server runs elsewhere)", file=sys.stderr, flush=True))
    except rigkey.RigKeyError as exc:
        raise ParameterError("key", str(exc)) from exc
    backend = build()
    return run_agent(backend, args.host, port, key=key, faults=faults, log=sys.stdout,
                     realtime=not args.normal_priority, max_watchdog_ms=max_watchdog_ms)
