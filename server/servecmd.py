"""`quartercar serve`: the rig server's start (docs/cli.md §serve).

The settings, the rig file, the rig key and the data folder are checked first, each a
one-line error (exit 2) rather than a traceback from the app's start; the listening socket is
bound here, so a port in use is one line too; the address line is printed only once the
server answers (after the app's lifespan startup and once it listens).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import socket
import sys
from typing import TYPE_CHECKING, Any

from sim.errors import ParameterError
from sim.userinput import load_rig_file

if TYPE_CHECKING:
    import uvicorn


def cmd_serve(args: argparse.Namespace) -> int:
    """Validate the settings (one line on error), then run uvicorn with one worker."""
    import pydantic

    from server.settings import Settings

    given = {k: v for k, v in (("host", args.host), ("port", args.port), ("data", args.data),
                               ("rig", args.rig), ("rig_file", args.rig_file),
                               ("rig_key_file", args.rig_key), ("token", args.token),
                               ("allowed_hosts", args.allowed_host),
                               ("allowed_origins", args.allowed_origin)) if v is not None}
    try:
        settings = Settings(**given)
    except pydantic.ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "settings"
        raise ParameterError(where, str(first["msg"]).removeprefix("Value error, ")) from exc
    load_rig_file(args.rig_file)  # a bad rig file is one line here, not a traceback later
    if settings.rig != "sim":  # the same for the rig key (made here on first use)
        from wire import rigkey

        try:
            rigkey.load(settings.rig_key_file, on_create=lambda path: print(
                f"quartercar: made a new rig key in {path} (copy it to the agent's machine "
                "if the agent runs elsewhere)", file=sys.stderr, flush=True))
        except rigkey.RigKeyError as exc:
            raise ParameterError("rig_key_file", str(exc)) from exc
    _check_data_folder(settings.data)
    sock = _bind(settings.host, settings.port)
    import uvicorn

    from server.app import create_app

    app = create_app(settings)
    port = sock.getsockname()[1]  # the port given, or the one the kernel chose for 0
    shown = f"[{settings.host}]" if ":" in settings.host else settings.host
    line = f"quartercar: serving the API on http://{shown}:{port} (data in {settings.data})"
    # no per-message deflate: compressing every 2 kB frame once per client cost ~15 % of a
    # core for 50 clients and saved 30 % of the bytes (bench/stream_benchmark.py)
    # the WebSocket protocol: uvicorn's, parsing a flooding client a slice at a time
    config = uvicorn.Config(app, workers=1, log_level="warning", ws_max_size=65536,
                            ws_per_message_deflate=False,
                            ws="server.wsprotocol:FairWebSocketProtocol")
    server = _announcing_server(config, line)
    # uvicorn shuts down cleanly on SIGINT or SIGTERM, then raises that signal again: SIGTERM
    # ends the process by it (143), SIGINT arrives here as KeyboardInterrupt: exit 0
    with sock, contextlib.suppress(KeyboardInterrupt):
        server.run(sockets=[sock])
    return 0


def _bind(host: str, port: int) -> socket.socket:
    """The listening address, bound here as uvicorn binds it (SO_REUSEADDR, IPv6 for an
    address with a colon) so that a port in use is one line and exit code 2, not uvicorn's
    error after the app has started. uvicorn listens on it and serves."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        if exc.errno == errno.EADDRINUSE:
            raise ParameterError("port", f"{where} is in use by another program: choose "
                                 "another --port") from exc
        if exc.errno == errno.EACCES:
            raise ParameterError("port", f"{where} needs privileges this user lacks (ports "
                                 "below 1024): choose another --port") from exc
        raise ParameterError("host", f"cannot bind {where}: {exc.strerror or exc}") from exc
    return sock


def _announcing_server(config: uvicorn.Config, line: str) -> uvicorn.Server:
    """A uvicorn Server that prints `line` on stderr once it answers: after the app's
    lifespan startup (the loop process and the store are up) and after it listens."""
    import uvicorn

    class AnnouncingServer(uvicorn.Server):
        async def startup(self, sockets: list[socket.socket] | None = None) -> None:
            await super().startup(sockets)
            if self.started:
                print(line, file=sys.stderr, flush=True)

    return AnnouncingServer(config)


def _check_data_folder(folder: Any) -> None:
    """Open the run store once so that a folder held by another server, or one that cannot
    be written, is a one-line error here rather than a traceback from the app's start."""
    from server.store import Store, StoreBusyError

    try:
        Store(folder).close()
    except StoreBusyError as exc:
        raise ParameterError("data", str(exc)) from exc
    except OSError as exc:
        raise ParameterError("data", f"cannot use {str(folder)!r}: {exc.strerror or exc}"
                             ) from exc
