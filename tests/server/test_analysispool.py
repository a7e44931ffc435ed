"""The analysis pool and its routes: computed in worker processes, the numbers of the CLI,
bounded admission (503 with Retry-After when full), the bode size cap (422), a dead worker
replaced."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import multiprocessing
import os
import signal
import time
from collections.abc import Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from live_server import Server

from server.analysis import bode_json, lqr_document, modes_document
from server.analysispool import ANALYSIS_NICE, AnalysisBusy, AnalysisPool
from server.app import create_app
from server.cli import main
from server.settings import Settings
from sim.errors import ParameterError
from sim.lqr import LqrWeights
from sim.params import RigConfig

pytestmark = pytest.mark.slow
WEIGHTS = LqrWeights.named("ride-moderate")
RELEASE_TIMEOUT_S = 60.0


@contextlib.contextmanager
def held_worker(pool: AnalysisPool, tmp_path: Path) -> Iterator[Future[tuple[str, Any]]]:
    """A job that holds its worker until the block ends, whatever the machine's speed: it
    reads a FIFO, which blocks until the test opens the other end and closes it."""
    gate = tmp_path / "gate"
    os.mkfifo(gate)
    hold = pool.submit(gate.read_bytes)
    try:
        yield hold
    finally:
        deadline = time.monotonic() + RELEASE_TIMEOUT_S
        while True:  # ENXIO until the worker has opened the FIFO for reading
            try:
                os.close(os.open(gate, os.O_WRONLY | os.O_NONBLOCK))
                break
            except OSError:
                assert time.monotonic() < deadline, "the held job never opened its gate"
                time.sleep(0.01)
        assert hold.result(timeout=RELEASE_TIMEOUT_S) == ("ok", b"")


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = Settings(data=tmp_path_factory.mktemp("data"), analysis_workers=1,
                        analysis_queue=0)
    with TestClient(create_app(settings)) as c:
        yield c


def cli_bode(tmp_path: Path, points: int) -> dict[str, list[float]]:
    out = tmp_path / "bode.csv"
    assert main(["bode", "--points", str(points), "--out", str(out)]) == 0
    with out.open(newline="") as f:
        rows = list(csv.reader(f))
    return {name: [float(row[i]) for row in rows[1:]] for i, name in enumerate(rows[0])}


def test_bode_of_the_largest_size_has_the_numbers_of_the_cli(client: TestClient,
                                                             tmp_path: Path) -> None:
    cap = Settings.model_fields["bode_max_points"].default
    r = client.get("/api/bode", params={"points": cap})
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/json"
    assert r.json() == cli_bode(tmp_path, cap)  # exactly: both print each float's repr


def test_modes_and_lqr_are_the_documents_of_the_cli(client: TestClient) -> None:
    assert client.get("/api/modes").json() == modes_document(RigConfig())
    lqr = client.get("/api/lqr", params={"q_rattle": 1e4, "q_tire": 1e5, "r_force": 1e-4})
    assert lqr.json() == lqr_document(RigConfig(), LqrWeights(1e4, 1e5, 1e-4))


def test_bode_beyond_the_cap_is_422_naming_the_field_and_the_cap(client: TestClient) -> None:
    cap = Settings.model_fields["bode_max_points"].default
    r = client.get("/api/bode", params={"points": cap + 1})
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["query", "points"]
    assert f"must be <= {cap}" in err["msg"] and "bode_max_points" in err["msg"]
    assert str(cap + 1) in err["msg"]


def test_a_bad_range_in_the_worker_is_the_models_422(client: TestClient) -> None:
    r = client.get("/api/bode", params={"f_min": 10, "f_max": 1})
    assert r.status_code == 422
    (err,) = r.json()["detail"]
    assert err["loc"] == ["query", "f_max_hz"]
    assert "f_max_hz" in err["msg"]


def test_a_full_pool_answers_503_with_retry_after_then_serves_again(client: TestClient,
                                                                    tmp_path: Path) -> None:
    pool: AnalysisPool = client.app.state.analysis  # type: ignore[attr-defined]
    assert pool.capacity == 1
    with held_worker(pool, tmp_path) as hold:  # the one worker
        for path in ("/api/bode", "/api/lqr", "/api/modes"):
            r = client.get(path)
            assert r.status_code == 503, path
            assert r.headers["retry-after"] == "1"
            assert "analysis busy" in r.json()["detail"]
            assert "retry" in r.json()["detail"]
        assert not hold.done()  # the 503s came while the pool was full
    assert pool.in_flight == 0
    assert client.get("/api/bode", params={"points": 10}).status_code == 200


def test_with_a_token_a_full_pool_still_asks_for_it_first(tmp_path: Path) -> None:
    settings = Settings(data=tmp_path / "data", token="a-token-of-sixteen-chars",
                        analysis_workers=1, analysis_queue=0)
    with TestClient(create_app(settings)) as c:
        pool: AnalysisPool = c.app.state.analysis  # type: ignore[attr-defined]
        with held_worker(pool, tmp_path) as hold:
            assert c.get("/api/bode").status_code == 401
            bearer = {"Authorization": "Bearer a-token-of-sixteen-chars"}
            assert c.get("/api/bode", headers=bearer).status_code == 503
            c.cookies.set("quartercar_token", "a-token-of-sixteen-chars")
            assert c.get("/api/modes").status_code == 503
            assert not hold.done()


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_admission_counts_running_and_waiting_jobs_and_refuses_beyond(tmp_path: Path) -> None:
    pool = AnalysisPool(workers=1, queue=1)
    try:
        pool.start()[0].result(timeout=120)
        with held_worker(pool, tmp_path) as first:
            second = pool.submit(bode_json, RigConfig(), WEIGHTS, 1.0, 10.0, 3)  # waits
            assert pool.in_flight == 2
            with pytest.raises(AnalysisBusy, match="analysis busy: 1 worker"):
                pool.submit(bode_json, RigConfig(), WEIGHTS, 1.0, 10.0, 3)
            assert not first.done() and not second.done()  # the first holds the worker
        assert second.result(timeout=120)[0] == "ok"
        assert pool.in_flight == 0
        small = run(pool.run(bode_json, RigConfig(), WEIGHTS, 1.0, 10.0, 3))
        assert json.loads(small)["freq_hz"] == pytest.approx([1.0, 10**0.5, 10.0])
        with pytest.raises(ParameterError, match="f_max_hz") as caught:
            run(pool.run(bode_json, RigConfig(), WEIGHTS, 10.0, 1.0, 3))
        assert caught.value.field == "f_max_hz"
    finally:
        pool.close()
    with pytest.raises(AnalysisBusy, match="closed"):
        pool.submit(bode_json, RigConfig(), WEIGHTS, 1.0, 10.0, 3)


def test_a_killed_worker_is_replaced() -> None:
    before = {p.pid for p in multiprocessing.active_children()}
    pool = AnalysisPool(workers=1, queue=0)
    try:
        pool.start()[0].result(timeout=120)
        (worker,) = [p for p in multiprocessing.active_children() if p.pid not in before]
        assert worker.pid is not None
        os.kill(worker.pid, signal.SIGKILL)
        worker.join(timeout=30)
        with pytest.raises(AnalysisBusy, match="died and was replaced"):
            run(pool.run(bode_json, RigConfig(), WEIGHTS, 1.0, 10.0, 3))
        assert pool.in_flight == 0
        again = run(pool.run(bode_json, RigConfig(), WEIGHTS, 1.0, 10.0, 3))
        assert len(json.loads(again)["freq_hz"]) == 3
    finally:
        pool.close()


@pytest.mark.parametrize(("workers", "queue"), [(0, 1), (1, -1)])
def test_bad_pool_sizes_are_refused(workers: int, queue: int) -> None:
    with pytest.raises(ValueError, match="workers must be >= 1"):
        AnalysisPool(workers, queue)


def _children(pid: int) -> list[int]:
    """The pids whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_a_killed_server_leaves_no_analysis_worker_behind(tmp_path: Path) -> None:
    server = Server(tmp_path / "data")
    server.start()
    try:
        assert server.proc is not None
        assert server.get("/api/bode?points=3").status_code == 200  # the worker is up
        workers = [p for p in _children(server.proc.pid)
                   if os.getpriority(os.PRIO_PROCESS, p) >= ANALYSIS_NICE]
        assert workers, "no analysis worker found"
        server.kill()  # SIGKILL to the web process alone, as a crash
        deadline = time.monotonic() + 20.0
        while any(Path(f"/proc/{p}").exists() for p in workers):
            assert time.monotonic() < deadline, "an analysis worker outlived its server"
            time.sleep(0.05)
    finally:
        server.stop()
