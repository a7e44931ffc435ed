"""WebSocket /api/stream: the qcs1 live stream of SPEC 8 (docs/stream-protocol.md).

On connect: hello (the current run, channels, units, rate). Then whatever the hub queues for
this client: run_started, events, stats (text) and sample frames (binary), sent by this
connection's own task so that a slow client only ever delays itself. A client may send
{"type": "ping"}; it gets {"type": "pong"}.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server import protocol
from server.auth import websocket_token_ok
from server.rig import Rig

router = APIRouter()


def hello_message(rig: Rig) -> str:
    from sim.simulator import COLUMNS, UNITS

    live = rig.live
    info = protocol.RunInfo(live[0], live[1].name, "running") if live else None
    rate = live[1].control_rate_hz if live else None
    return protocol.dumps(protocol.hello(info, COLUMNS, [UNITS[c] for c in COLUMNS], rate))


@router.websocket("/api/stream")
async def stream(websocket: WebSocket) -> None:
    if not websocket_token_ok(websocket):
        await websocket.close(code=4401, reason="operator token required")
        return
    await websocket.accept()
    rig: Rig = websocket.app.state.rig
    client = rig.hub.connect()
    client.push(hello_message(rig))

    async def send() -> None:
        while True:
            item = await client.next_item()
            if item is None:
                return
            if isinstance(item, bytes):
                await websocket.send_bytes(item)
            else:
                await websocket.send_text(item)
            client.sent(item)

    async def receive() -> None:
        while True:
            text = await websocket.receive_text()
            try:
                protocol.parse_client_message(text)
            except protocol.ProtocolError as exc:
                client.push(protocol.dumps(protocol.error(str(exc))))
                continue
            client.push(protocol.dumps(protocol.pong()))

    sender = asyncio.create_task(send())
    receiver = asyncio.create_task(receive())
    try:
        await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        rig.hub.disconnect(client)
        for task in (sender, receiver):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
