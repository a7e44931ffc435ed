"""The rig as the web side sees it: one loop worker and its supervisor, the run store and its
recorder, the stream hub, the pump, and the run's lifecycle (server.lifecycle).

`Rig` is created and closed by the app's lifespan and reached by handlers through
`get_rig` (RigDep). It owns the rules that span those parts: one live run at a time
(RigBusy), the scenario validated once and its size capped before anything is stored
(ParameterError), gains through the safety gate before they reach the loop (GateRefused
with the reason), e-stop answered whatever else is going on, no run started while the loop
process is down or the store cannot write (LoopDown, StorageRefused; docs/safety.md
§Storage failure, §Loop supervision), and `health()`. It raises its own exceptions
(server.rigerrors), never HTTP ones: server.app maps them to status codes, so the CLI and
the tests can drive a run through this object alone.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from fastapi import Request

from server.channels import Channels, for_rig
from server.hub import StreamHub
from server.lifecycle import Ending, Lifecycle, LiveRun
from server.looperrors import RigRefused, RigUnavailable, WorkerBusy, WorkerError
from server.pump import Pump
from server.recorder import Recorder, StorageFailure, StorageUnavailableError
from server.rigerrors import (
    GateRefused,
    LoopDown,
    LoopRefused,
    RigBusy,
    RigUnreachable,
    StorageRefused,
)
from server.runstatus import LIVE_STATUSES, Pace, RunStatus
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
        self.channels: Channels = for_rig(self.network)
        # the gate's model of the rig (sim.gate): a network rig acts at least one period
        # late; a run measures its link's delay (server.netrun) and reports it in LoopStats
        self.delay_ticks = 1 if self.network else 0
        key = rigkey.load(settings.rig_key_file) if self.network else None
        self.worker = LoopWorker(config, frame_interval_s=settings.frame_interval_s,
                                 rig_url=settings.rig if self.network else None, rig_key=key)
        self.worker.start()
        # a storage failure presses the e-stop from whichever thread finds it (server.pump)
        self.recorder = Recorder(self.store, stall_s=settings.storage_stall_s,
                                 on_failure=self._storage_failed)
        self.recorder.start()
        self.lifecycle = Lifecycle()
        self.pump = Pump(self.worker, self.recorder, self.hub, loop, self.lifecycle)
        self.supervisor = Supervisor(self.worker, spare=settings.loop_spare)
        self._live_gains: dict[str, Any] = {}  # accepted live changes, for the gate
        self.pump.start()
        self.supervisor.start()

    def close(self) -> None:
        # a run cut short by the server stopping is "interrupted" (docs/api.md §Run
        # statuses), not "stopped"
        self.lifecycle.server_stopping()
        self.supervisor.stop()
        self.supervisor.join(timeout=10.0)
        self.worker.close()
        self.pump.stop()
        self.pump.join(timeout=5.0)
        self.hub.close_all()
        if self.recorder.close(timeout_s=10.0):  # else a write hangs: leave the store open
            self.store.close()

    # -- runs -----------------------------------------------------------------------------

    def scenario_of(self, scenario: dict[str, Any] | None, preset: str | None) -> Scenario:
        """The request's test, validated once (ParameterError on any bad field)."""
        if (scenario is None) == (preset is None):
            raise ParameterError("scenario", "give exactly one of scenario or preset")
        if preset is not None:
            from sim.presets import preset as preset_scenario

            scenario = preset_scenario(preset)
        assert scenario is not None
        return scenario_from_mapping(scenario)

    def start_run(self, scenario: Scenario, pace: Pace | str | None = None) -> dict[str, Any]:
        """Store the validated test and hand it to the loop: {"id", "status": "queued"}.
        ParameterError, GateRefused, RigBusy, LoopRefused, LoopDown, RigUnreachable or
        StorageRefused, with nothing left live."""
        chosen = Pace(pace or self.settings.pace)  # ValueError cannot come: API and
        if self.network:                            # settings take only a Pace's text
            from sim.rigloop import check_rig_scenario

            check_rig_scenario(scenario)  # a rig has a voice coil and no true state
            if chosen is not Pace.REALTIME:
                raise ParameterError("pace", "a network rig runs in real time: use realtime")
            from sim.gate import check_gains

            # real hardware: the test's own gains must be stable with the rig's least delay;
            # the loop judges them again with the delay it measures (RigRefused below)
            verdict = check_gains(scenario, self.config, delay_ticks=self.delay_ticks)
            if not verdict.stable:
                raise GateRefused(f"the gate refuses this test on the network rig: "
                                  f"{verdict.reason}")
        self.check_run_size(scenario)
        self.lifecycle.reserve()
        try:
            return self._start(scenario, chosen)
        finally:
            self.lifecycle.release()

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

    def _start(self, scenario: Scenario, pace: Pace) -> dict[str, Any]:
        """The start, with this thread the only one starting (Lifecycle.reserve)."""
        down = self.loop_problem()
        if down is not None:  # refused before anything is stored
            raise LoopDown(f"{down}; try again in a few seconds")
        if self.recorder.failure is not None:
            still = self.recorder.probe(STORE_TIMEOUT_S)
            if still is not None:
                raise StorageRefused(refused_for(still))
        try:
            run_id = self.recorder.create_run(scenario.name, scenario,
                                              self.config.describe(), self.channels.names,
                                              scenario.control_rate_hz, pace,
                                              timeout_s=STORE_TIMEOUT_S)
        except StorageUnavailableError as exc:
            latched = self.recorder.failure
            raise StorageRefused(refused_for(latched) if latched else str(exc)) from exc
        # live before the loop can end it: its RunEnded clears this
        self.lifecycle.queued(run_id, scenario, self.channels, pace)
        self._live_gains = {}
        try:
            self.worker.start_run(run_id, scenario, pace)
        except WorkerError as exc:
            refusal: Exception
            if isinstance(exc, WorkerBusy):
                error, refusal = "the rig was busy", RigBusy(str(exc))
            elif isinstance(exc, RigRefused):  # the measured link is too slow for the gains
                error, refusal = str(exc), LoopRefused(str(exc))
            elif isinstance(exc, RigUnavailable):  # the agent is not there, or does not fit
                error, refusal = str(exc), RigUnreachable(str(exc))
            else:  # the loop process is gone: the supervisor restarts it
                error = f"the rig's loop failed: {exc}"
                refusal = LoopDown(f"the rig's loop is not running ({exc}); it is being "
                                   "restarted: try again in a few seconds")
            self._finish(self.lifecycle.refused(run_id, error))
            raise refusal from exc
        except BaseException as exc:  # e.g. a ParameterError from the loop: nothing runs
            self._finish(self.lifecycle.refused(run_id, f"the loop refused the run: {exc}"))
            raise
        return {"id": run_id, "status": RunStatus.QUEUED}

    def _finish(self, ending: Ending) -> None:
        self.recorder.finish(ending.run_id, ending.status, ending.metrics, ending.error)

    def stop_run(self, run_id: int) -> dict[str, Any]:
        self.lifecycle.require_live(run_id)
        try:
            self.worker.stop_run(run_id)
        except WorkerError as exc:
            raise LoopRefused(str(exc)) from exc
        return {"id": run_id, "status": RunStatus.STOPPED}

    def estop(self, pressed_at: float | None = None) -> tuple[int, int | None]:
        """Press the e-stop: shared memory only, never waits (server.estop answers it).
        (the press's number for worker.estop_ack, the live run's id or None)."""
        number = self.worker.estop(pressed_at)
        live = self.lifecycle.live
        return number, live.run_id if live else None

    def change_gains(self, run_id: int, loop: str, gains: dict[str, Any]) -> dict[str, Any]:
        from sim.gate import MAX_DELAY_TICKS, check_gains
        from sim.pid import PidGains

        live = self.lifecycle.require_live(run_id)
        scenario = live.scenario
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
        delay = max(self.delay_ticks, live.delay_ticks or 0)
        verdict = check_gains(scenario, self.config, **{**self._live_gains, **kwargs},
                              delay_ticks=min(delay, MAX_DELAY_TICKS))
        if not verdict.stable:
            raise GateRefused(verdict.reason)
        try:
            index = self.worker.set_gains(loop, applied, run_id=run_id)
        except WorkerError as exc:
            raise LoopRefused(str(exc)) from exc
        self._live_gains.update(kwargs)
        return {"loop": loop, "gains": applied, "index": index, "gate": verdict.reason}

    @property
    def live_gains(self) -> dict[str, Any]:
        """The live run's accepted gain changes as the gate sees them (check_gains' keyword
        arguments; empty before the first, and after a new run starts)."""
        return dict(self._live_gains)

    @property
    def live(self) -> LiveRun | None:
        """The run holding the rig, if any: its id, scenario, channels, pace, status."""
        return self.lifecycle.live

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

    def list_runs(self, limit: int, offset: int = 0, **filters: Any) -> list[dict[str, Any]]:
        """A page of the stored runs (Store.list_runs: offset, filters), ends overlaid."""
        runs = self.store.list_runs(limit=limit, offset=offset, **filters)
        for run in runs:
            _overlay(run, self.recorder.ended(run["id"]))
        return runs

    def _storage_failed(self, failure: StorageFailure) -> None:
        # any thread (the recorder's, the pump's): only the shared-memory e-stop, no lock
        self.worker.estop()


STORE_TIMEOUT_S = 2.0
"""How long a start request waits for the store (the probe, creating the run)."""


def refused_for(failure: StorageFailure) -> str:
    """The 503 text while the store is failing."""
    return f"{failure.reason}; no run starts until the store can write again"


def _overlay(run: dict[str, Any], ended: tuple[str, str | None] | None) -> None:
    if ended is not None and run["status"] in LIVE_STATUSES:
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
