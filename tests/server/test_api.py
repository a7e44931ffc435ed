"""The HTTP API with FastAPI's TestClient: routes, errors, runs, CSV, gains, e-stop, token."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from rig_runs import wait_end, wait_status

from server.app import create_app
from server.settings import Settings
from server.tracecsv import write_trace_csv
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import simulate


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("data")
    with TestClient(create_app(Settings(data=data))) as c:
        yield c


def offline_csv(name: str) -> str:
    trace, _ = simulate(scenario_from_mapping(preset(name)))
    out = io.StringIO()
    write_trace_csv(out, trace.data)
    return out.getvalue()


def test_a_limit_trip_ends_the_run_tripped_apart_from_the_estop(client: TestClient) -> None:
    """The default 37.5 mm travel limit stops a runaway gain before it diverges: the run is
    "tripped" with its trip event (no end event of its own), not "estopped"."""
    runaway = {"name": "runaway", "controller": {"kind": "lqr", "K": [5000, 0, 0, 0]}}
    r = client.post("/api/runs", json={"scenario": runaway, "pace": "fast"})
    assert r.status_code == 201, r.text
    run = wait_end(client, r.json()["id"])
    assert (run["status"], run["error"]) == ("tripped", None)
    assert [e["kind"] for e in run["events"]] == ["trip"]
    assert run["events"][0]["limit"] == "suspension_travel_limit_m"
    assert run["metrics"] is not None  # over every recorded row, as for an e-stop
    listed = next(x for x in client.get("/api/runs").json() if x["id"] == run["id"])
    assert listed["status"] == "tripped"


def test_health_presets_params(client: TestClient) -> None:
    assert client.get("/api/health").json()["status"] == "ok"
    names = [p["name"] for p in client.get("/api/presets").json()]
    assert "bump-passive" in names
    params = client.get("/api/params").json()
    assert {"rig", "actuator", "sensors", "limits"} <= set(params)
    mass = next(r for r in params["rig"] if r["name"] == "sprung_mass_kg")
    assert (mass["value"], mass["unit"]) == (7.088, "kg")


def test_a_fast_run_finishes_and_its_csv_equals_quartercar_simulate(client: TestClient) -> None:
    r = client.post("/api/runs", json={"preset": "bump-passive", "pace": "fast"})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    run = wait_end(client, run_id)
    assert run["status"] == "finished"
    assert run["metrics"]["rms_acc_s"] > 0
    csv = client.get(f"/api/runs/{run_id}/csv")
    assert csv.status_code == 200
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text == offline_csv("bump-passive")
    listed = client.get("/api/runs").json()
    assert listed[0]["id"] == run_id


def test_one_live_run_at_a_time_then_stop(client: TestClient) -> None:
    long = {"scenario": {"name": "long", "road": {"kind": "sine", "amplitude_m": 0.001,
                                                  "frequency_hz": 2.0}, "duration_s": 30.0}}
    first = client.post("/api/runs", json=long).json()["id"]
    wait_status(client, first, {"running"})
    second = client.post("/api/runs", json={"preset": "bump-passive"})
    assert second.status_code == 409
    assert f"run {first}" in second.json()["detail"]
    mid = client.get(f"/api/runs/{first}/csv")
    assert mid.status_code == 200
    assert mid.text.startswith("t,zr,zs,zu")
    assert client.post(f"/api/runs/{first}/stop").json()["status"] == "stopped"
    assert wait_end(client, first)["status"] == "stopped"
    assert client.post(f"/api/runs/{first}/stop").status_code == 409


def test_live_gains_go_through_the_gate_and_are_events(client: TestClient) -> None:
    run_id = client.post("/api/runs", json={"preset": "force-sine-0.5hz"}).json()["id"]
    wait_status(client, run_id, {"running"})
    ok = client.patch(f"/api/runs/{run_id}/gains",
                      json={"force_pid": {"kp": 0.6, "ki": 40.0, "kd": 0.0}})
    assert ok.status_code == 200, ok.text
    index = ok.json()["index"]
    refused = client.patch(f"/api/runs/{run_id}/gains",
                           json={"force_pid": {"kp": 5000.0, "ki": 40.0, "kd": 0.0}})
    assert refused.status_code == 409
    assert "unstable" in refused.json()["detail"]
    client.post(f"/api/runs/{run_id}/stop")
    run = wait_end(client, run_id)
    changes = [e for e in run["events"] if e["kind"] == "gain_change"]
    assert [e["index"] for e in changes] == [index]
    late = client.patch(f"/api/runs/{run_id}/gains",
                        json={"force_pid": {"kp": 0.5, "ki": 40.0, "kd": 0.0}})
    assert late.status_code == 409


def test_estop_always_answers_and_ends_a_run_estopped(client: TestClient) -> None:
    assert client.post("/api/estop").status_code == 200  # nothing running
    run_id = client.post("/api/runs", json={"preset": "bump-lqr"}).json()["id"]
    wait_status(client, run_id, {"running"})
    assert client.post("/api/estop").status_code == 200
    run = wait_end(client, run_id)
    assert run["status"] == "estopped"
    assert any(e["kind"] == "estop" for e in run["events"])


@pytest.mark.parametrize(("body", "field"), [
    ({"scenario": {"duration_s": -1}}, "duration_s"),
    ({"scenario": {"duration_s": 1e9}}, "duration_s"),
    ({"scenario": {"duration_s": "long"}}, "duration_s"),
    ({"scenario": {"road": {"kind": "pothole"}}}, "kind"),
    ({"scenario": {"road": {"kind": "bump", "speed_mps": 0}}}, "speed_mps"),
    ({"preset": "no-such-test"}, "preset"),
    ({"preset": "bump-passive", "pace": "warp"}, "pace"),
    ({"scenario": {}, "preset": "bump-passive"}, "scenario"),
    ({"colour": "red"}, "colour"),
])
def test_bad_run_requests_get_422_naming_the_field(client: TestClient, body: dict,
                                                   field: str) -> None:
    before = client.get("/api/runs").json()
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    assert field in r.text
    assert client.get("/api/runs").json() == before


def test_malformed_json_and_unknown_ids(client: TestClient) -> None:
    r = client.post("/api/runs", content=b"{not json", headers={"content-type":
                                                                   "application/json"})
    assert r.status_code == 422
    for path in ("/api/runs/999999", "/api/runs/999999/csv"):
        assert client.get(path).status_code == 404
    assert client.post("/api/runs/999999/stop").status_code == 404
    assert client.patch("/api/runs/999999/gains", json={"skyhook": {"c_sky_Nspm": 1}}
                        ).status_code == 404
    assert client.get("/api/runs/abc").status_code == 422
    assert client.get("/api/runs/0").status_code == 404


def test_analysis_routes(client: TestClient) -> None:
    modes = client.get("/api/modes").json()
    assert modes["natural_frequencies_rad_s"] == pytest.approx([12.346, 87.877], abs=1e-3)
    lqr = client.get("/api/lqr", params={"weights": "ride-heavy"}).json()
    assert all(re < 0 for re, _ in lqr["closed_loop_poles"])
    bode = client.get("/api/bode", params={"points": 50}).json()
    assert len(bode["freq_hz"]) == 50
    assert np.all(np.array(bode["passive_H_A"]) > 0)
    assert client.get("/api/bode", params={"points": 1}).status_code == 422
    assert client.get("/api/lqr", params={"weights": "comfy"}).status_code == 422
    stats = client.get("/api/stats").json()
    assert set(stats["loop"]) >= {"rate_hz", "ticks", "lateness_p50_ms", "lateness_p99_ms",
                                  "lateness_max_ms", "overruns"}


def test_a_token_guards_every_route_but_health_and_estop(tmp_path: Path) -> None:
    token = "t0ken-for-the-test-rig"
    with TestClient(create_app(Settings(data=tmp_path, token=token))) as c:
        assert c.get("/api/health").status_code == 200
        assert c.post("/api/estop").status_code == 200
        assert c.get("/api/runs").status_code == 401
        assert c.get("/api/runs", headers={"Authorization": f"Bearer {token}"}
                     ).status_code == 200
        c.cookies.set("quartercar_token", token)
        assert c.get("/api/presets").status_code == 200
        c.cookies.clear()
        assert c.get("/openapi.json").status_code == 401
        assert c.get("/openapi.json", headers={"Authorization": f"Bearer {token}"}
                     ).status_code == 200


def test_a_public_bind_without_a_token_is_refused() -> None:
    with pytest.raises(ValueError, match="needs an operator token"):
        Settings(host="0.0.0.0")


def test_non_finite_and_oversized_input_is_refused_without_a_500(client: TestClient) -> None:
    r = client.post("/api/runs", content=b'{"scenario": {"duration_s": NaN}}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422
    run_id = client.post("/api/runs", json={"preset": "force-sine-0.5hz"}).json()["id"]
    wait_status(client, run_id, {"running"})
    nan = client.patch(f"/api/runs/{run_id}/gains",
                       content=b'{"force_pid": {"kp": NaN, "ki": 40, "kd": 0}}',
                       headers={"content-type": "application/json"})
    assert nan.status_code == 422
    mixed = client.patch(f"/api/runs/{run_id}/gains",
                         json={"lqr": {"weights": "ride-heavy", "K": [1, 2, 3, 4]}})
    assert mixed.status_code in (409, 422)
    client.post(f"/api/runs/{run_id}/stop")
    wait_end(client, run_id)
    huge = b'{"scenario": {"name": "' + b"x" * (9 * 1024 * 1024) + b'"}}'
    r = client.post("/api/runs", content=huge, headers={"content-type": "application/json"})
    assert r.status_code == 413


def test_a_server_stopping_mid_run_leaves_it_interrupted(tmp_path: Path) -> None:
    long = {"scenario": {"name": "cut-short", "road": {"kind": "sine", "amplitude_m": 0.001,
                                                       "frequency_hz": 2.0},
                         "duration_s": 30.0}}
    with TestClient(create_app(Settings(data=tmp_path))) as c:
        run_id = c.post("/api/runs", json=long).json()["id"]
        wait_status(c, run_id, {"running"})
        time.sleep(0.3)
    with TestClient(create_app(Settings(data=tmp_path))) as c:
        run = c.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "interrupted"
        assert run["error"] == "the server stopped while the run was going"
        assert run["metrics"]["duration_s"] > 0.1  # closed by the stopping server itself
        assert len(c.get(f"/api/runs/{run_id}/csv").text.splitlines()) > 100


def test_every_refusal_of_the_coordinator_has_its_http_status() -> None:
    """HTTP only at the edge: server.app maps each of server.rigerrors to 409 or 503."""
    from server import rigerrors
    from server.app import rig_error_status

    expected = {"RigBusy": 409, "RunNotLive": 409, "GateRefused": 409, "LoopRefused": 409,
                "LoopDown": 503, "RigUnreachable": 503, "StorageRefused": 503}
    kinds = {cls.__name__: cls for cls in vars(rigerrors).values()
             if isinstance(cls, type) and issubclass(cls, rigerrors.RigError)
             and cls is not rigerrors.RigError}
    assert set(kinds) == set(expected)
    for name, cls in kinds.items():
        error = cls(3) if cls is rigerrors.RunNotLive else cls("why")
        assert rig_error_status(error) == expected[name], name
