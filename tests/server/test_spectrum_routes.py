"""A recorded run in frequency through the API (server/spectrumroutes.py, docs/api.md
§Analysis): runs made by the real loop process at pace "fast", their PSD and their measured
response against the model, computed in the real analysis pool from the real store."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from rig_runs import start, trace, wait_end
from waiting import wait_until

from server.app import create_app
from server.settings import Settings
from sim.bode import frequency_response
from sim.linear import design_model
from sim.lqr import LqrWeights, design_lqr
from sim.params import Mechanics

MECH = Mechanics()


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(data=tmp_path_factory.mktemp("data")))) as c:
        yield c


def finished(client: TestClient, scenario: dict[str, Any]) -> int:
    run_id = start(client, scenario, pace="fast")
    assert wait_end(client, run_id)["status"] == "finished"
    return run_id


def sine_run(client: TestClient, amplitude_m: float, frequency_hz: float, duration_s: float,
             **more: Any) -> int:
    return finished(client, {"road": {"kind": "sine", "amplitude_m": amplitude_m,
                                      "frequency_hz": frequency_hz},
                             "duration_s": duration_s, **more})


@pytest.fixture(scope="module")
def linear_sine(client: TestClient) -> int:
    """Passive, the linear plant (the design model itself, RK4 at 1 ms), 0.5 mm at 5 Hz."""
    return sine_run(client, 0.0005, 5.0, 8.0, plant="linear")


def small_signal(mech: Mechanics) -> Mechanics:
    """The nonlinear rig of docs/physics.md §3 linearised at rest: tanh(a·v/2) → a·v/2 gives
    the damper bs = Cd·a/2 + cd and the rails' frictions b1 = C2·a2/2, b2 = C1·a1/2."""
    return dataclasses.replace(
        mech,
        linear_damping_Ns_per_m=mech.damper_coulomb_N * mech.damper_slope_s_per_m / 2
        + mech.damper_viscous_Ns_per_m,
        linear_sprung_friction_Ns_per_m=mech.sprung_friction_coulomb_N
        * mech.sprung_friction_slope_s_per_m / 2,
        linear_unsprung_friction_Ns_per_m=mech.unsprung_friction_coulomb_N
        * mech.unsprung_friction_slope_s_per_m / 2)


def model_H(mech: Mechanics, response: str, f_hz: Any, K: Any = None) -> np.ndarray:
    loop = "passive" if K is None else "active"
    r = frequency_response(design_model(mech), np.zeros(4) if K is None else K, f_hz)
    return np.asarray(getattr(r, f"{loop}_{response}"))


def test_psd_of_a_stored_channel_integrates_to_its_time_domain_rms(client: TestClient,
                                                                   linear_sine: int) -> None:
    """rms = √(Σ PSD·Δf) against the std of the same samples read from the CSV: equal within
    the window's leakage for a 5 Hz sine in 1 s segments (< 1 %, tests/sim/test_spectrum.py);
    the PSD peaks at the road frequency."""
    r = client.get(f"/api/runs/{linear_sine}/psd", params={"channel": "acc_s"})
    assert r.status_code == 200, r.text
    doc = r.json()
    acc = trace(client, linear_sine)["acc_s"]
    assert doc["n_samples"] == acc.size and doc["live"] is False
    assert doc["rms"] == pytest.approx(float(np.std(acc)), rel=0.01)
    assert doc["rms_time"] == pytest.approx(float(np.std(acc)), rel=1e-9)
    assert doc["unit"] == "m/s²" and doc["psd_unit"] == "(m/s²)²/Hz"
    n = acc.size  # the default segment: largest power of two <= min(n/8, 4 s × rate)
    assert doc["segment_s"] == 2 ** math.floor(math.log2(min(n / 8, 4000))) / 1000.0
    f, p = np.array(doc["f_hz"]), np.array(doc["psd"])
    assert f[int(np.argmax(p))] == pytest.approx(5.0, abs=1 / doc["segment_s"])
    assert math.sqrt(float(np.sum(p)) * (f[1] - f[0])) == pytest.approx(doc["rms"], rel=1e-9)

    linear = client.get(f"/api/runs/{linear_sine}/psd",
                        params={"channel": "zsusp", "segment_s": 2.0, "detrend": "linear"})
    assert linear.status_code == 200, linear.text
    assert linear.json()["segment_s"] == 2.0 and linear.json()["psd_unit"] == "m²/Hz"


def test_sine_response_of_the_linear_plant_is_the_model(client: TestClient,
                                                        linear_sine: int) -> None:
    """The linear plant is the design model: the fitted |H_A| and phase equal the model's up
    to the RK4 error (~(ωh)⁴ ≈ 1e-6) and what is left of the start transient in the second
    half (e^(−1.54 · 4 s) ≈ 0.2 % of its start, itself a fraction of the response): 0.5 %."""
    for response in ("H_A", "H_RS", "H_TD"):
        r = client.get(f"/api/runs/{linear_sine}/response", params={"response": response})
        assert r.status_code == 200, r.text
        doc = r.json()
        assert doc["kind"] == "sine" and doc["f_hz"] == [5.0]
        (measured,), (model,) = doc["magnitude"], doc["model"]["magnitude"]
        assert model == pytest.approx(abs(model_H(MECH, response, [5.0])[0]), rel=1e-12)
        assert measured == pytest.approx(model, rel=5e-3), response
        assert doc["phase_deg"][0] == pytest.approx(doc["model"]["phase_deg"][0], abs=0.5)
        assert doc["residual"]["output"] < 0.01 and doc["residual"]["input"] < 1e-9
        assert doc["model"]["controller"] == "passive"
        assert doc["notes"] == []  # the run's stored parameters were read back
        assert doc["window"]["periods"] == 20  # 4 s of the second half at 5 Hz


def test_sine_response_of_the_nonlinear_rig_at_small_amplitude(client: TestClient) -> None:
    """The nonlinear rig at 0.2 mm, 1 Hz: its damper and rail frictions act in their small-
    signal range (|a·v/2| < 0.1 here, tanh's error under 0.4 %), i.e. as the linear model
    with bs = 550 N·s/m, b1 = 40, b2 = 25 (`small_signal`), not the design model's bs = 25:
    the measured |H_A| is the small-signal model's within 1 % and 27 % below the design
    model the route compares with, which the answer shows (docs/physics.md §19)."""
    run_id = sine_run(client, 0.0002, 1.0, 8.0)
    doc = client.get(f"/api/runs/{run_id}/response").json()
    (measured,), (design,) = doc["magnitude"], doc["model"]["magnitude"]
    expected = abs(model_H(small_signal(MECH), "H_A", [1.0])[0])
    assert measured == pytest.approx(expected, rel=0.01)
    assert design == pytest.approx(abs(model_H(MECH, "H_A", [1.0])[0]), rel=1e-12)
    assert measured / design < 0.8  # the design model's damping is the damper's viscous part


def test_measured_channels_and_lqr_model(client: TestClient) -> None:
    """source=measured uses the transducers (noise, filters): the sine fit's residual is larger
    than the true state's, the gain close; an LQR run's model is the closed loop with its K."""
    run_id = sine_run(client, 0.001, 3.0, 6.0, plant="linear",
                      controller={"kind": "lqr", "weights": "ride-moderate"})
    true = client.get(f"/api/runs/{run_id}/response", params={"response": "H_RS"}).json()
    meas = client.get(f"/api/runs/{run_id}/response",
                      params={"response": "H_RS", "source": "measured"}).json()
    assert meas["output"] == "zsusp_meas" and true["output"] == "zsusp"
    assert meas["magnitude"][0] == pytest.approx(true["magnitude"][0], rel=0.05)
    assert meas["residual"]["output"] > true["residual"]["output"]
    K = design_lqr(design_model(MECH), LqrWeights.named("ride-moderate")).K
    assert true["model"]["controller"] == "lqr"
    np.testing.assert_allclose(true["model"]["K"], K, rtol=1e-9)
    model = abs(model_H(MECH, "H_RS", [3.0], K)[0])
    assert true["model"]["magnitude"][0] == pytest.approx(model, rel=1e-9)
    assert true["magnitude"][0] == pytest.approx(model, rel=0.01)


def test_skyhook_model_and_a_controller_without_one(client: TestClient) -> None:
    """Skyhook Fa = −c_sky·żs is the state feedback K = [0, c_sky, 0, 0]; a force_pid test
    (its force is a waveform, not a feedback) has no road-response model: null, and a note.

    The measured point is 1.7 % below the continuous model: the loop holds the force over
    each 1 ms tick (half a tick of delay), and skyhook passes it straight into z̈s
    (c_sky/ms = 42 1/s of the 4.1 1/s |H_A|); the gap falls with the period (0.33 % at
    5 kHz, measured offline), so 3 % here."""
    sky = sine_run(client, 0.0005, 4.0, 4.0, plant="linear",
                   controller={"kind": "skyhook", "c_sky_Nspm": 300.0})
    doc = client.get(f"/api/runs/{sky}/response").json()
    assert doc["model"]["controller"] == "skyhook" and doc["model"]["K"] == [0, 300, 0, 0]
    model = abs(model_H(MECH, "H_A", [4.0], np.array([0.0, 300.0, 0.0, 0.0]))[0])
    assert doc["model"]["magnitude"][0] == pytest.approx(model, rel=1e-9)
    assert doc["magnitude"][0] == pytest.approx(model, rel=0.03)
    pid = sine_run(client, 0.0005, 4.0, 2.0, actuator={"kind": "voice_coil"},
                   controller={"kind": "force_pid",
                               "reference": {"kind": "sine", "amplitude_N": 1.0,
                                             "frequency_hz": 0.5}})
    doc = client.get(f"/api/runs/{pid}/response").json()
    assert doc["model"] == {"controller": "force_pid", "K": None, "magnitude": None,
                            "phase_deg": None, "curve": None}
    assert "a force_pid test has no road-response model" in doc["notes"]
    assert len(doc["magnitude"]) == 1


def test_chirp_response_against_the_model_with_coherence(client: TestClient) -> None:
    """A 1-20 Hz chirp, 0.5 mm, 30 s, linear plant: H1 = Pxy/Pxx over the band in 2 s
    segments. Where γ² > 0.9 (most of the band; not at the body mode near 2 Hz, where the
    sweep passes faster than the lightly damped mode settles) |H_A| is the model's within
    10 % (measured: 8.6 % at the wheel-hop peak, 14 Hz, the segment's resolution against the
    mode's 1.8 Hz bandwidth) and within 1 % at the median."""
    run_id = finished(client, {"road": {"kind": "chirp", "amplitude_m": 0.0005, "f0_hz": 1.0,
                                        "f1_hz": 20.0}, "duration_s": 30.0, "plant": "linear"})
    r = client.get(f"/api/runs/{run_id}/response", params={"response": "H_A"})
    assert r.status_code == 200, r.text
    doc = r.json()
    f, mag = np.array(doc["f_hz"]), np.array(doc["magnitude"])
    coh, model = np.array(doc["coherence"]), np.array(doc["model"]["magnitude"])
    assert doc["kind"] == "chirp" and doc["band_hz"] == [1.0, 20.0]
    assert f.min() >= 1.0 and f.max() <= 20.0 and f.size == coh.size == model.size
    assert np.all((coh >= 0) & (coh <= 1 + 1e-12))
    coherent = coh > 0.9
    assert coherent.mean() > 0.8
    err = np.abs(mag[coherent] / model[coherent] - 1)
    assert err.max() < 0.10 and float(np.median(err)) < 0.01
    np.testing.assert_allclose(model, np.abs(model_H(MECH, "H_A", f)), rtol=1e-9)
    curve = doc["model"]["curve"]
    assert curve["f_hz"][0] <= 0.5 and curve["f_hz"][-1] >= 40.0


def test_refusals_name_the_field_and_range(client: TestClient, linear_sine: int) -> None:
    def detail(path: str, **params: Any) -> tuple[int, str, list[Any]]:
        r = client.get(path, params=params)
        body = r.json()["detail"]
        return r.status_code, body[0]["msg"] if isinstance(body, list) else body, (
            body[0]["loc"] if isinstance(body, list) else [])

    base = f"/api/runs/{linear_sine}"
    status, msg, loc = detail(f"{base}/psd", channel="nope")
    assert status == 422 and loc == ["query", "channel"] and "acc_s" in msg
    status, msg, loc = detail(f"{base}/psd", channel="t")
    assert status == 422 and "must be one of the run's channels" in msg
    status, msg, loc = detail(f"{base}/psd", channel="acc_s", segment_s=100)
    assert status == 422 and loc == ["query", "segment_s"]
    assert msg == ("segment_s: must be >= 0.256 s (256 samples at 1000 Hz) and <= 8.001 s "
                   "(the 8001 samples recorded), got 100")
    status, msg, loc = detail(f"{base}/psd", channel="acc_s", segment_s=0.1)
    assert status == 422 and loc == ["query", "segment_s"]
    status, msg, loc = detail(f"{base}/psd", channel="acc_s", detrend="quadratic")
    assert status == 422 and loc == ["query", "detrend"]
    status, msg, loc = detail(f"{base}/psd", channel="zsusp_ref")  # NaN: not a position test
    assert status == 422 and "zsusp_ref has 8001 non-finite sample(s)" in msg
    status, msg, loc = detail(f"{base}/response", response="H_X")
    assert status == 422 and loc == ["query", "response"]
    status, msg, loc = detail(f"{base}/response", source="guess")
    assert status == 422 and loc == ["query", "source"]
    assert detail("/api/runs/9999/psd", channel="acc_s")[0] == 404
    assert detail("/api/runs/9999/response")[0] == 404

    bump = finished(client, {"road": {"kind": "bump"}, "duration_s": 1.0})
    status, msg, loc = detail(f"/api/runs/{bump}/response")
    assert status == 422 and msg == (f"response: needs a sine or chirp road; run {bump} has a "
                                     "bump road")
    short = finished(client, {"road": {"kind": "sine", "amplitude_m": 0.001,
                                       "frequency_hz": 5.0}, "duration_s": 0.1})
    status, msg, loc = detail(f"/api/runs/{short}/psd", channel="acc_s")
    assert status == 422 and loc == ["query", "run_id"] and "at least 256" in msg


def test_a_live_run_is_analysed_on_the_samples_stored_so_far(client: TestClient) -> None:
    """A realtime LQR run, asked mid-way: the answer says live and covers what was stored;
    after a live change of its weights the response's notes say the model is for the gains
    as started."""
    run_id = start(client, {"road": {"kind": "sine", "amplitude_m": 0.001, "frequency_hz": 5.0},
                            "controller": {"kind": "lqr", "weights": "ride-moderate"},
                            "duration_s": 20.0}, pace="realtime")
    try:
        wait_until(lambda: client.get(f"/api/runs/{run_id}").json()["n_samples"] > 1000,
                   "1000 samples stored", timeout_s=30.0)
        doc = client.get(f"/api/runs/{run_id}/psd", params={"channel": "acc_s"}).json()
        assert doc["live"] is True and 1000 <= doc["n_samples"] < 20001
        assert doc["notes"] and "stored so far" in doc["notes"][0]
        response = client.get(f"/api/runs/{run_id}/response").json()
        assert response["live"] is True and response["f_hz"] == [5.0]
        assert not any("gains changed" in n for n in response["notes"])
        r = client.patch(f"/api/runs/{run_id}/gains", json={"lqr": {"weights": "ride-heavy"}})
        assert r.status_code == 200, r.text

        def noted() -> bool:  # the event is stored by the recorder's thread, soon after
            notes = client.get(f"/api/runs/{run_id}/response").json()["notes"]
            return any("gains changed during the run" in n for n in notes)

        wait_until(noted, "the gain change in the response's notes", timeout_s=10.0)
    finally:
        client.post(f"/api/runs/{run_id}/stop")
        wait_end(client, run_id)


def test_a_full_analysis_pool_answers_503_with_retry_after(tmp_path: Any) -> None:
    """The pool's one place taken (as a long job would take it): both routes answer 503
    with Retry-After before reading the run, as the fixed analysis routes do."""
    settings = Settings(data=tmp_path, analysis_workers=1, analysis_queue=0)
    with TestClient(create_app(settings)) as c:
        c.app.state.analysis.admit()  # type: ignore[attr-defined]
        for path in ("/api/runs/1/psd?channel=acc_s", "/api/runs/1/response"):
            r = c.get(path)
            assert r.status_code == 503, r.text
            assert r.headers["retry-after"] == "1"
            assert "analysis busy" in r.json()["detail"]
