"""WebSocket /api/stream: the qcs1 live stream (docs/stream-protocol.md).

On connect: hello (the current run, and the channels, units and rate its frames carry; with
no run, the channels this server's rig would carry). Then whatever the hub queues for
this client: run_started, events, stats (text) and sample frames (binary), sent by this
connection's own task so that a slow client only ever delays itself. A client may send
{"type": "ping"}; it gets {"type": "pong"}.

What a client sends is rate-limited before it is even parsed (server.ratelimit, with
settings stream_messages_per_s and stream_message_burst): a message over the limit is
ignored (counted in the client's messages_ignored) and a client that keeps flooding is
closed with code 1008, so that one client's flood costs the event loop, the other clients
and the e-stop next to nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.auth import websocket_token_ok
from server.ratelimit import CLOSE_CODE, CLOSE_REASON, MessageLimit, Verdict
from server.rig import Rig
from server.runstatus import RunStatus
from wire import qcs1 as protocol

router = APIRouter()


def hello_message(rig: Rig) -> str:
    """The hello of a client joining now: the live run's own channels (a network rig's
    frames carry more than the simulator's), else those of the rig this server drives."""
    live = rig.live
    info = protocol.RunInfo(live.run_id, live.name, RunStatus.RUNNING) if live else None
    rate = live.scenario.control_rate_hz if live else None
    channels = live.channels if live else rig.channels
    return protocol.dumps(protocol.hello(info, list(channels.names), list(channels.units),
                                         rate))


@router.websocket("/api/stream")
async def stream(websocket: WebSocket) -> None:
    if not websocket_token_ok(websocket):
        await websocket.close(code=4401, reason="operator token required")
        return
    await websocket.accept()
    rig: Rig = websocket.app.state.rig
    settings = websocket.app.state.settings
    limit = MessageLimit(settings.stream_messages_per_s, settings.stream_message_burst)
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

    async def receive() -> bool:
        """Until the client leaves (False) or floods (True: close it with CLOSE_CODE)."""
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return False
            verdict = limit.message(time.monotonic())
            if verdict is Verdict.CLOSE:
                return True
            if verdict is Verdict.IGNORE:
                client.messages_ignored += 1
                continue
            text = message.get("text")
            if text is None:
                client.reply(protocol.dumps(protocol.error(
                    'binary messages are not accepted; send the text {"type": "ping"}')))
                continue
            try:
                protocol.parse_client_message(text)
            except protocol.ProtocolError as exc:
                client.reply(protocol.dumps(protocol.error(str(exc))))
                continue
            client.reply(protocol.dumps(protocol.pong()))

    sender = asyncio.create_task(send())
    receiver = asyncio.create_task(receive())
    flooded = False
    try:
        await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
        flooded = receiver.done() and not receiver.cancelled() and \
            receiver.exception() is None and receiver.result()
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        rig.hub.disconnect(client)
        for task in (sender, receiver):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
    if flooded:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
            await websocket.close(code=CLOSE_CODE, reason=CLOSE_REASON)
