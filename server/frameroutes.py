"""GET /api/runs/{run_id}/frames: a run's stored samples as qcs1 binary sample frames
(docs/api.md §GET /api/runs/{run_id}/frames, docs/stream-protocol.md).

The answer is `application/octet-stream`, the concatenation of frames
``wire.qcs1.encode_frame(run_id, first_index, rows)``, the same bytes the live stream sends
for the same samples: a client that reads the stream decodes the backfill with the same
decoder. Each frame holds at most FRAME_SAMPLES samples of every recorded column, in the
run's recorded order (its ``columns``, also in the header X-Qcs1-Channels). The samples
are read from the store READ_ROWS at a time while the answer streams, so a request holds at
most that many rows in memory; one request gives at most MAX_SAMPLES samples.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Depends, Query
from fastapi.responses import StreamingResponse

from server.api import RigDep, run_or_404
from server.auth import require_token
from server.jsonbody import CheckedJsonRoute
from server.store import Store
from sim.errors import ParameterError
from wire import qcs1

router = APIRouter(prefix="/api", dependencies=[Depends(require_token)],
                   route_class=CheckedJsonRoute)

MAX_SAMPLES = 1_800_000
"""Samples one request may ask for: 30 min at 1 kHz (about 160 MB of frames for the 22
columns of a simulated run)."""
FRAME_SAMPLES = 4096
"""Samples per frame at most (the last frame of an answer may be shorter)."""
READ_ROWS = 4 * FRAME_SAMPLES
"""Rows read from the store at a time."""
MAX_INDEX = 2**53
"""The largest index a query may name (a browser's numbers are exact below it)."""
MEDIA_TYPE = "application/octet-stream"
CHANNELS_HEADER = "X-Qcs1-Channels"

IndexQuery = Annotated[int, Query(ge=0, le=MAX_INDEX)]
OptionalIndexQuery = Annotated[int | None, Query(ge=0, le=MAX_INDEX)]


def frame_range(from_index: int, to_index: int | None, stored: int) -> tuple[int, int]:
    """The samples [start, stop) to send for a query: ``to_index`` checked against
    ``from_index`` and MAX_SAMPLES (ParameterError naming to_index and the accepted range),
    both clipped to the ``stored`` rows; no ``to_index``: what is stored now, at most
    MAX_SAMPLES from ``from_index``."""
    if to_index is None:
        stop = min(stored, from_index + MAX_SAMPLES)
    else:
        if to_index < from_index:
            raise ParameterError("to_index", f"must be >= from_index ({from_index}), "
                                 f"got {to_index}")
        if to_index - from_index > MAX_SAMPLES:
            raise ParameterError(
                "to_index", f"must be <= from_index + {MAX_SAMPLES} ({from_index + MAX_SAMPLES}"
                f": at most {MAX_SAMPLES} samples, 30 min at 1 kHz, per request), "
                f"got {to_index}")
        stop = min(stored, to_index)
    start = min(from_index, stop)
    return start, stop


def frames(store: Store, run_id: int, start: int, stop: int) -> Iterator[bytes]:
    """The qcs1 frames of the stored samples [start, stop), read READ_ROWS at a time."""
    at = start
    while at < stop:
        rows = store.read_samples(run_id, at, min(at + READ_ROWS, stop))
        if len(rows) == 0:
            return  # nothing more stored (cannot happen: committed rows stay)
        for offset in range(0, len(rows), FRAME_SAMPLES):
            yield qcs1.encode_frame(run_id, at + offset, rows[offset:offset + FRAME_SAMPLES])
        at += len(rows)


@router.get("/runs/{run_id}/frames",
            summary="stored samples [from_index, to_index) as qcs1 sample frames (also mid-run)",
            response_class=StreamingResponse)
def run_frames(run_id: int, rig: RigDep, from_index: IndexQuery = 0,
               to_index: OptionalIndexQuery = None) -> StreamingResponse:
    run = run_or_404(rig, run_id)
    stored = rig.store.sample_count(run_id)
    start, stop = frame_range(from_index, to_index, stored)
    columns = ",".join(str(c) for c in run["columns"])
    return StreamingResponse(frames(rig.store, run_id, start, stop), media_type=MEDIA_TYPE,
                             headers={CHANNELS_HEADER: columns, "Cache-Control": "no-store"})
