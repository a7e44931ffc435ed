"""The rig as the web side sees it: one loop worker, the run store, the stream hub, the pump.

`Rig` is created and closed by the app's lifespan and reached by handlers through
`get_rig` (RigDep). It owns the rules that span those parts: one live run at a time (409),
the scenario validated before anything is stored (422), gains through the safety gate before
they reach the loop (409 with the reason), e-stop answered whatever else is going on.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

from fastapi import HTTPException, Request

from server import rigkey
from server.hub import StreamHub
from server.pump import Pump
from server.settings import Settings
from server.store import Store
from server.worker import (
    LoopStats,
    LoopWorker,
    RigRefused,
    RigUnavailable,
    WorkerBusy,
    WorkerError,
)
from sim.errors import ParameterError
from sim.params import RigConfig
from sim.scenario import Scenario, scenario_from_mapping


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
        self.pump = Pump(self.worker, self.store, self.hub, loop)
        self._lock = threading.Lock()
        self._live: tuple[int, Scenario] | None = None
        self._live_gains: dict[str, Any] = {}  # accepted live changes, for the gate
        self.pump.listeners.append(self._on_message)
        self.pump.start()

    def close(self) -> None:
        # a run cut short by the server stopping is "interrupted" (SPEC 7), not "stopped"
        self.pump.shutting_down = True
        self.worker.close()
        self.pump.stop()
        self.pump.join(timeout=5.0)
        self.hub.close_all()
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
        with self._lock:
            if self._live is not None:
                raise HTTPException(409, f"run {self._live[0]} holds the rig; stop it first")
            from sim.rigloop import RIG_COLUMNS
            from sim.simulator import COLUMNS

            run_id = self.store.create_run(validated.name, validated.to_mapping(),
                                           self.config.describe(),
                                           RIG_COLUMNS if self.network else COLUMNS,
                                           validated.control_rate_hz, chosen)
            try:
                self.worker.start_run(run_id, validated.to_mapping(), chosen)
            except WorkerBusy as exc:
                self.store.finish(run_id, "failed", None, "the rig was busy")
                raise HTTPException(409, str(exc)) from exc
            except RigRefused as exc:  # the measured link is too slow for these gains
                self.store.finish(run_id, "failed", None, str(exc))
                raise HTTPException(409, str(exc)) from exc
            except RigUnavailable as exc:  # the agent is not there, or does not fit
                self.store.finish(run_id, "failed", None, str(exc))
                raise HTTPException(503, str(exc)) from exc
            except WorkerError as exc:  # the loop process is gone: say so, keep nothing live
                self.store.finish(run_id, "failed", None, f"the rig's loop failed: {exc}")
                raise HTTPException(503, f"the rig's loop is not running ({exc}); restart "
                                    "the server") from exc
            self._live = (run_id, validated)
            self._live_gains = {}
            self._measured_delay_ticks = None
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

    def _on_message(self, message: object) -> None:
        from server.worker import RunEnded

        if isinstance(message, LoopStats) and message.link is not None:
            live = self._live
            if live is not None and live[0] == message.run_id:
                self._measured_delay_ticks = int(message.link["delay_ticks"])
        if isinstance(message, RunEnded):
            with self._lock:
                if self._live is not None and self._live[0] == message.run_id:
                    self._live = None


def _lqr_gain(config: RigConfig, gains: dict[str, Any]) -> list[float]:
    """K from a live LQR change, parsed exactly as a scenario's lqr controller is (one of K,
    a weights name, or q_rattle/q_tire/r_force with ride-moderate for those left out)."""
    from sim.controller import controller_from_mapping

    controller = controller_from_mapping({"kind": "lqr", **gains}, duration_s=1.0)
    return [float(g) for g in controller.gain(config.mechanics)]


def get_rig(request: Request) -> Rig:
    rig: Rig = request.app.state.rig
    return rig
