"""GET /api/runs/{run_id}/frames with FastAPI's TestClient against a real rig and store:
the answer is the stored samples, as the qcs1 frames wire.qcs1 decodes, equal to the CSV's
values cast to float32; from_index/to_index are honoured; bad ids and ranges are 404/422."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator

import httpx2 as httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rig_runs import wait_end

from server.app import create_app
from server.frameroutes import CHANNELS_HEADER, FRAME_SAMPLES, MAX_SAMPLES
from server.settings import Settings
from wire import qcs1


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("data")
    with TestClient(create_app(Settings(data=data))) as c:
        yield c


@pytest.fixture(scope="module")
def run_id(client: TestClient) -> int:
    """A finished bump-passive run (3 s at 1 kHz: 3001 samples), run fast."""
    r = client.post("/api/runs", json={"preset": "bump-passive", "pace": "fast"})
    assert r.status_code == 201, r.text
    run = wait_end(client, r.json()["id"])
    assert run["status"] == "finished"
    return int(run["id"])


def split_frames(body: bytes) -> list[qcs1.Frame]:
    """The frames one after another in ``body`` (each one's length from its header)."""
    out: list[qcs1.Frame] = []
    at = 0
    while at < len(body):
        _, _, _, n_samples, n_channels = qcs1.HEADER.unpack_from(body, at)
        size = qcs1.HEADER_SIZE + 4 * n_samples * n_channels
        out.append(qcs1.decode_frame(body[at:at + size]))
        at += size
    return out


def csv_values(client: TestClient, run_id: int) -> tuple[list[str], np.ndarray]:
    """The CSV's columns (t the first) and its values as float64 (nan for "nan")."""
    rows = list(csv.reader(io.StringIO(client.get(f"/api/runs/{run_id}/csv").text)))
    values = np.array([[float(v) for v in row] for row in rows[1:]], dtype=np.float64)
    return rows[0], values


def test_the_whole_run_is_the_stored_samples_as_qcs1_frames(client: TestClient,
                                                             run_id: int) -> None:
    r = client.get(f"/api/runs/{run_id}/frames")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream"
    columns, values = csv_values(client, run_id)
    run = client.get(f"/api/runs/{run_id}").json()
    assert r.headers[CHANNELS_HEADER].split(",") == run["columns"] == columns
    frames = split_frames(r.content)
    assert all(f.run_id == run_id and f.n_samples <= FRAME_SAMPLES for f in frames)
    assert [f.first_index for f in frames] == list(range(0, 3001, FRAME_SAMPLES))
    got = np.concatenate([f.rows() for f in frames])
    assert got.shape == (3001, len(columns)) == (run["n_samples"], len(run["columns"]))
    expected = values.astype(np.float32)  # the stream's float32 of the stored float64
    np.testing.assert_array_equal(got, expected)  # NaN where NaN (zsusp_ref), bit for bit


def test_from_and_to_index_give_exactly_that_range(client: TestClient, run_id: int) -> None:
    _, values = csv_values(client, run_id)
    r = client.get(f"/api/runs/{run_id}/frames", params={"from_index": 1234, "to_index": 2000})
    assert r.status_code == 200, r.text
    frames = split_frames(r.content)
    assert frames[0].first_index == 1234
    got = np.concatenate([f.rows() for f in frames])
    np.testing.assert_array_equal(got, values[1234:2000].astype(np.float32))
    # only from: to what is stored; a to beyond it is clipped to it
    tail = split_frames(client.get(f"/api/runs/{run_id}/frames?from_index=2990").content)
    assert [(f.first_index, f.n_samples) for f in tail] == [(2990, 11)]
    clipped = client.get(f"/api/runs/{run_id}/frames?from_index=2990&to_index=9000").content
    assert clipped == client.get(f"/api/runs/{run_id}/frames?from_index=2990").content
    # an empty range, or one past the end: 200 with no frames
    for query in ("from_index=5&to_index=5", "from_index=5000"):
        empty = client.get(f"/api/runs/{run_id}/frames?{query}")
        assert (empty.status_code, empty.content) == (200, b""), query


def test_an_unknown_run_is_404(client: TestClient, run_id: int) -> None:
    for bad in (run_id + 1000, 0, 2**40):
        r = client.get(f"/api/runs/{bad}/frames")
        assert r.status_code == 404, (bad, r.text)
        assert r.json()["detail"] == f"run {bad} not found"
    assert client.get("/api/runs/abc/frames").status_code == 422


def field_error(r: httpx.Response) -> tuple[list[str], str]:
    assert r.status_code == 422, r.text
    (entry,) = r.json()["detail"]
    return entry["loc"], entry["msg"]


def test_bad_ranges_are_422_naming_the_field_and_the_range(client: TestClient,
                                                           run_id: int) -> None:
    loc, msg = field_error(client.get(f"/api/runs/{run_id}/frames?from_index=-1"))
    assert loc == ["query", "from_index"] and "greater than or equal to 0" in msg
    loc, msg = field_error(client.get(f"/api/runs/{run_id}/frames?to_index=-3"))
    assert loc == ["query", "to_index"] and "greater than or equal to 0" in msg
    loc, msg = field_error(client.get(f"/api/runs/{run_id}/frames?from_index=10&to_index=9"))
    assert (loc, msg) == (["query", "to_index"], "to_index: must be >= from_index (10), got 9")
    too_far = 100 + MAX_SAMPLES + 1
    loc, msg = field_error(
        client.get(f"/api/runs/{run_id}/frames?from_index=100&to_index={too_far}"))
    assert loc == ["query", "to_index"]
    assert f"<= from_index + {MAX_SAMPLES} ({100 + MAX_SAMPLES}" in msg and str(too_far) in msg
    # the largest range allowed is not refused (clipped to what is stored)
    ok = client.get(f"/api/runs/{run_id}/frames?from_index=100&to_index={100 + MAX_SAMPLES}")
    assert ok.status_code == 200
    loc, _ = field_error(client.get(f"/api/runs/{run_id}/frames?from_index=x"))
    assert loc == ["query", "from_index"]
