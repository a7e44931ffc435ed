"""The rig as the web side sees it: one loop worker and its supervisor, the run store and its
recorder, the stream hub, the pump.

`Rig` is created and closed by the app's lifespan and reached by handlers through
`get_rig` (RigDep). It owns the rules that span those parts: one live run at a time (409),
the scenario validated and its size capped before anything is stored (422), gains through
the safety gate before they reach the loop (409 with the reason), e-stop answered whatever
else is going on, no run started while the loop process is down or the store cannot write
(503 with the reason; docs/safety.md §Storage failure, §Loop supervision), and `health()`.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

from fastapi import HTTPException, Request

from server.hub import StreamHub
from server.looperrors import RigRefused, RigUnavailable, WorkerBusy, WorkerError
from server.loopmessages import LoopStats
from server.pump import Pump
from server.recorder import Recorder, StorageFailure, StorageUnavailableError
from server.settings import Settings
from server.store import Store
from server.supervisor import Supervisor
from server.worker import LoopWorker
from sim.errors import ParameterError
from sim.params import RigConfig
from sim.scenario import Scenario, scenario_from_mapping
from wire import rigkey


class Rig:
    """The one rig this server drives: the simulator, or a network rig (settings.rig)."""

    def __init__(self, settings: Settings, config: RigConfig,
                 loop: asyncio.AbstractEventLoop) -> None:
        self.settings = settings
        self.config = config
        self.store = Store(settings.data)
        self.hub = StreamHub(limit=settings.client_queue_frames)
        self.network = settings.rig != "sim"
        # the gate's model of the rig (sim.gate): a network rig acts at least one period
        # late; a run measures its link's delay (server.netrun) and reports it in LoopStats
        self.delay_ticks = 1 if self.network else 0
        self._measured_delay_ticks: int | None = None  # the live run's, from its LoopStats
        key = rigkey.load(settings.rig_key_file) if self.network else None
        self.worker = LoopWorker(config, frame_interval_s=settings.frame_interval_s,
                                 rig_url=settings.rig if self.network else None, rig_key=key)
        self.worker.start()
        # a storage failure presses the e-stop from whichever thread finds it (server.pump)
        self.recorder = Recorder(self.store, stall_s=settings.storage_stall_s,
                                 on_failure=self._storage_failed)
        self.recorder.start()
        self.pump = Pump(self.worker, self.recorder, self.hub, loop)
        self.supervisor = Supervisor(self.worker, spare=settings.loop_spare)
        self._lock = threading.Lock()  # never held while waiting for the loop or the disk
        self._live: tuple[int, Scenario] | None = None
        self._starting = False
        self._live_gains: dict[str, Any] = {}  # accepted live changes, for the gate
        self.pump.listeners.append(self._on_message)
        self.pump.start()
        self.supervisor.start()

    def close(self) -> None:
        # a run cut short by the server stopping is "interrupted" (SPEC 7), not "stopped"
        self.pump.shutting_down = True
        self.supervisor.stop()
        self.supervisor.join(timeout=10.0)
        self.worker.close()
        self.pump.stop()
        self.pump.join(timeout=5.0)
        self.hub.close_all()
        if self.recorder.close(timeout_s=10.0):  # else a write hangs: leave the store open
            self.store.close()

    # -- runs -----------------------------------------------------------------------------

    def start_run(self, *, scenario: dict[str, Any] | None, preset: str | None,
                  pace: str | None) -> dict[str, Any]:
        if preset is not None:
            from sim.presets import preset as preset_scenario

            scenario = preset_scenario(preset)
        assert scenario is not None
        validated = scenario_from_mapping(scenario)  # 422 on any bad field, nothing stored
        chosen = pace or self.settings.pace
        if self.network:
            from sim.rigloop import check_rig_scenario

            check_rig_scenario(validated)  # 422: a rig has a voice coil and no true state
            if chosen != "realtime":
                raise ParameterError("pace", "a network rig runs in real time: use realtime")
            from sim.gate import check_gains

            # real hardware: the test's own gains must be stable with the rig's least delay;
            # the loop judges them again with the delay it measures (RigRefused below)
            verdict = check_gains(validated, self.config, delay_ticks=self.delay_ticks)
            if not verdict.stable:
                raise HTTPException(409, f"the gate refuses this test on the network rig: "
                                    f"{verdict.reason}")
        self.check_run_size(validated)
        with self._lock:
            if self._live is not None:
                raise HTTPException(409, f"run {self._live[0]} holds the rig; stop it first")
            if self._starting:
                raise HTTPException(409, "another run is being started")
            self._starting = True
        try:
            return self._start(validated, chosen)
        finally:
            with self._lock:
                self._starting = False

    def check_run_size(self, scenario: Scenario) -> None:
        """ParameterError (422) for a run over the cap: duration_s × control_rate_hz at most
        settings.max_run_samples (docs/safety.md §Run size)."""
        cap = self.settings.max_run_samples
        samples = scenario.duration_s * scenario.control_rate_hz
        if samples > cap + 1e-6:
            raise ParameterError("duration_s", (
                f"must be <= {cap / scenario.control_rate_hz:g} s at control_rate_hz "
                f"{scenario.control_rate_hz:g}: duration_s x control_rate_hz = {samples:.0f} "
                f"samples exceeds this server's max_run_samples = {cap} "
                f"(QUARTERCAR_MAX_RUN_SAMPLES), got {scenario.duration_s:g}"))

    def _start(self, validated: Scenario, chosen: str) -> dict[str, Any]:
        """The start, with this thread the only one starting (`_starting`)."""
        down = self.loop_problem()
        if down is not None:  # refused before anything is stored
            raise HTTPException(503, f"{down}; try again in a few seconds")
        if self.recorder.failure is not None:
            still = self.recorder.probe(STORE_TIMEOUT_S)
            if still is not None:
                raise HTTPException(503, refused_for(still))
        from sim.rigloop import RIG_COLUMNS
        from sim.simulator import COLUMNS

        try:
            run_id = self.recorder.create_run(validated.name, validated.to_mapping(),
                                              self.config.describe(),
                                              RIG_COLUMNS if self.network else COLUMNS,
                                              validated.control_rate_hz, chosen,
                                              timeout_s=STORE_TIMEOUT_S)
        except StorageUnavailableError as exc:
            latched = self.recorder.failure
            raise HTTPException(503, refused_for(latched) if latched else str(exc)) from exc
        self.pump.names[run_id] = validated.name
        with self._lock:  # live before the loop can end it: its RunEnded clears this
            self._live = (run_id, validated)
            self._live_gains = {}
            self._measured_delay_ticks = None
        try:
            self.worker.start_run(run_id, validated.to_mapping(), chosen)
        except WorkerError as exc:
            with self._lock:
                if self._live is not None and self._live[0] == run_id:
                    self._live = None
            self.pump.names.pop(run_id, None)
            if isinstance(exc, WorkerBusy):
                self.recorder.finish(run_id, "failed", None, "the rig was busy")
                raise HTTPException(409, str(exc)) from exc
            if isinstance(exc, RigRefused):  # the measured link is too slow for these gains
                self.recorder.finish(run_id, "failed", None, str(exc))
                raise HTTPException(409, str(exc)) from exc
            if isinstance(exc, RigUnavailable):  # the agent is not there, or does not fit
                self.recorder.finish(run_id, "failed", None, str(exc))
                raise HTTPException(503, str(exc)) from exc
            # the loop process is gone: the supervisor restarts it
            self.recorder.finish(run_id, "failed", None, f"the rig's loop failed: {exc}")
            raise HTTPException(503, f"the rig's loop is not running ({exc}); it is being "
                                "restarted: try again in a few seconds") from exc
        except BaseException as exc:  # e.g. a ParameterError from the loop: nothing runs
            with self._lock:
                self._live = None
            self.pump.names.pop(run_id, None)
            self.recorder.finish(run_id, "failed", None, f"the loop refused the run: {exc}")
            raise
        return {"id": run_id, "status": "queued"}

    def stop_run(self, run_id: int) -> dict[str, Any]:
        with self._lock:
            if self._live is None or self._live[0] != run_id:
                raise HTTPException(409, f"run {run_id} is not running")
        try:
            self.worker.stop_run(run_id)
        except WorkerError as exc:
            raise HTTPException(409, str(exc)) from exc
        return {"id": run_id, "status": "stopped"}

    def estop(self, pressed_at: float | None = None) -> tuple[int, int | None]:
        """Press the e-stop: shared memory only, never waits (server.estop answers it).
        (the press's number for worker.estop_ack, the live run's id or None)."""
        number = self.worker.estop(pressed_at)
        live = self._live
        return number, live[0] if live else None

    def change_gains(self, run_id: int, loop: str, gains: dict[str, Any]) -> dict[str, Any]:
        from sim.gate import MAX_DELAY_TICKS, check_gains
        from sim.pid import PidGains

        with self._lock:
            if self._live is None or self._live[0] != run_id:
                raise HTTPException(409, f"run {run_id} is not running")
            scenario = self._live[1]
        kwargs: dict[str, Any] = {}
        applied: dict[str, Any] = dict(gains)
        if loop in ("force_pid", "position_pid"):
            base = (scenario.actuator.force_pid if loop == "force_pid"
                    else scenario.controller.gains)
            corner = gains.get("derivative_filter_hz") or (
                base.derivative_filter_hz if base is not None else 100.0)
            pid = PidGains(gains["kp"], gains["ki"], gains["kd"], corner)
            kwargs[loop] = pid
            applied = pid.to_mapping()
        elif loop == "lqr":
            K = _lqr_gain(self.config, gains)
            kwargs["lqr_K"] = K
            applied = {"K": K}
        else:
            kwargs["skyhook_c_sky_Nspm"] = gains["c_sky_Nspm"]
        # the gate judges the loop as it will be: earlier live changes, then this one, with
        # the delay the loop measures now (the loop trips the run should it grow beyond the
        # new gains' delay margin)
        delay = max(self.delay_ticks, self._measured_delay_ticks or 0)
        verdict = check_gains(scenario, self.config, **{**self._live_gains, **kwargs},
                              delay_ticks=min(delay, MAX_DELAY_TICKS))
        if not verdict.stable:
            raise HTTPException(409, verdict.reason)
        try:
            index = self.worker.set_gains(loop, applied, run_id=run_id)
        except WorkerError as exc:
            raise HTTPException(409, str(exc)) from exc
        self._live_gains.update(kwargs)
        return {"loop": loop, "gains": applied, "index": index, "gate": verdict.reason}

    @property
    def live(self) -> tuple[int, Scenario] | None:
        """(run id, scenario) of the run holding the rig, if any."""
        return self._live

    def stats(self) -> dict[str, Any]:
        return {"loop": dict(self.pump.stats), "clients": self.hub.stats()}

    # -- health and the run records -------------------------------------------------------

    def loop_problem(self) -> str | None:
        """Why the loop process cannot take a run now (dead, or being restarted), or None."""
        problem = self.supervisor.problem
        if problem is None and not self.worker.alive:
            reason = self.worker.exit_reason
            problem = "the loop process is not running" + (f" ({reason})" if reason else "")
        return problem

    def health(self) -> dict[str, Any]:
        """status "ok", or "degraded" with the problems (the loop process, the storage)."""
        problems: list[dict[str, Any]] = []
        loop_down = self.loop_problem()
        if loop_down is not None:
            problems.append({"part": "loop", "reason": loop_down, "down": True})
        elif (recent := self.supervisor.recent_death(time.monotonic())) is not None:
            problems.append({"part": "loop", "reason": recent, "down": False})
        failure = self.recorder.failure
        if failure is not None:
            problems.append({"part": "storage", "reason": failure.reason,
                             "since": failure.since})
        return {"status": "degraded" if problems else "ok", "problems": problems,
                "loop_pid": self.worker.pid, "loop_restarts": self.supervisor.restarts,
                "loop_spare": ("ready" if self.worker.spare_ready else
                               "starting" if self.worker.has_spare else None)}

    def get_run(self, run_id: int) -> dict[str, Any] | None:
        """The stored run, with its end as decided when the store is failing and that end
        is not stored yet: the API never shows a run that ended as "running"."""
        run = self.store.get_run(run_id)
        if run is not None:
            _overlay(run, self.recorder.ended(run_id))
        return run

    def list_runs(self, limit: int) -> list[dict[str, Any]]:
        runs = self.store.list_runs(limit=limit)
        for run in runs:
            _overlay(run, self.recorder.ended(run["id"]))
        return runs

    def _storage_failed(self, failure: StorageFailure) -> None:
        # any thread (the recorder's, the pump's): only the shared-memory e-stop, no lock
        self.worker.estop()

    def _on_message(self, message: object) -> None:
        from server.loopmessages import RunEnded

        if isinstance(message, LoopStats) and message.link is not None:
            live = self._live
            if live is not None and live[0] == message.run_id:
                self._measured_delay_ticks = int(message.link["delay_ticks"])
        if isinstance(message, RunEnded):
            with self._lock:
                if self._live is not None and self._live[0] == message.run_id:
                    self._live = None


STORE_TIMEOUT_S = 2.0
"""How long a start request waits for the store (the probe, creating the run)."""


def refused_for(failure: StorageFailure) -> str:
    """The 503 text while the store is failing."""
    return f"{failure.reason}; no run starts until the store can write again"


def _overlay(run: dict[str, Any], ended: tuple[str, str | None] | None) -> None:
    if ended is not None and run["status"] in ("queued", "running"):
        run["status"], error = ended
        if "error" in run:
            run["error"] = error


def _lqr_gain(config: RigConfig, gains: dict[str, Any]) -> list[float]:
    """K from a live LQR change, parsed exactly as a scenario's lqr controller is (one of K,
    a weights name, or q_rattle/q_tire/r_force with ride-moderate for those left out)."""
    from sim.controller import controller_from_mapping

    controller = controller_from_mapping({"kind": "lqr", **gains}, duration_s=1.0)
    return [float(g) for g in controller.gain(config.mechanics)]


def get_rig(request: Request) -> Rig:
    rig: Rig = request.app.state.rig
    return rig
