"""server/lifecycle.py: every allowed and refused status change, and the one rule that
decides how a run ended (pure: no loop process, no store)."""

from __future__ import annotations

import itertools
import threading

import pytest

from server.channels import NETWORK_RIG, SIMULATED
from server.lifecycle import (
    INTERRUPTED,
    TRANSITIONS,
    Lifecycle,
    TransitionRefused,
    check_transition,
    decide_end,
)
from server.rigerrors import RigBusy, RunNotLive
from server.runstatus import END_STATUSES, Pace, RunStatus
from sim.scenario import scenario_from_mapping

SCENARIO = scenario_from_mapping({"name": "bump", "road": {"kind": "bump", "height_m": 0.02},
                                  "duration_s": 0.5})
TRIP = {"limit": "travel", "value": 0.03, "bound": 0.025, "reason": "travel beyond its bound"}
ALLOWED = {
    (RunStatus.QUEUED, RunStatus.RUNNING), (RunStatus.QUEUED, RunStatus.STOPPED),
    (RunStatus.QUEUED, RunStatus.ESTOPPED), (RunStatus.QUEUED, RunStatus.FAILED),
    (RunStatus.QUEUED, RunStatus.INTERRUPTED),
    *((RunStatus.RUNNING, end) for end in END_STATUSES),
}
"""Written out by hand, so that a change of TRANSITIONS must be made twice."""


@pytest.mark.parametrize(("old", "new"), list(itertools.product(RunStatus, RunStatus)))
def test_every_status_change_is_allowed_or_refused(old: RunStatus, new: RunStatus) -> None:
    if (old, new) in ALLOWED:
        check_transition(old, new)
        assert new in TRANSITIONS[old]
    else:
        with pytest.raises(TransitionRefused, match=f"a {old} run cannot become {new}"):
            check_transition(old, new)


def test_final_statuses_are_final_and_live_ones_hold_the_rig() -> None:
    assert [s for s in RunStatus if s.live] == [RunStatus.QUEUED, RunStatus.RUNNING]
    for status in END_STATUSES:
        assert status.final and TRANSITIONS[status] == frozenset()


def started(lifecycle: Lifecycle, run_id: int = 1) -> None:
    lifecycle.reserve()
    lifecycle.queued(run_id, SCENARIO, SIMULATED, Pace.FAST)
    lifecycle.release()
    assert lifecycle.started(run_id) is not None


# -- one start at a time ------------------------------------------------------------------


def test_a_start_reserves_the_rig_and_a_second_is_refused() -> None:
    lifecycle = Lifecycle()
    lifecycle.reserve()
    with pytest.raises(RigBusy, match="another run is being started"):
        lifecycle.reserve()
    live = lifecycle.queued(7, SCENARIO, NETWORK_RIG, Pace.REALTIME)
    lifecycle.release()
    assert (live.run_id, live.status, live.name, live.channels) == (
        7, RunStatus.QUEUED, "bump", NETWORK_RIG)
    with pytest.raises(RigBusy, match="run 7 holds the rig; stop it first"):
        lifecycle.reserve()
    assert lifecycle.require_live(7) is live
    with pytest.raises(RunNotLive, match="run 8 is not running"):
        lifecycle.require_live(8)


def test_queueing_without_a_reservation_is_refused() -> None:
    lifecycle = Lifecycle()
    with pytest.raises(TransitionRefused, match="reserved"):
        lifecycle.queued(1, SCENARIO, SIMULATED, Pace.FAST)
    assert lifecycle.live is None


def test_only_one_of_many_threads_reserves() -> None:
    lifecycle = Lifecycle()
    won: list[bool] = []
    barrier = threading.Barrier(8)

    def attempt() -> None:
        barrier.wait()
        try:
            lifecycle.reserve()
            won.append(True)
        except RigBusy:
            won.append(False)

    threads = [threading.Thread(target=attempt) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(won) == [False] * 7 + [True]


def test_a_refused_start_frees_the_rig_as_failed() -> None:
    lifecycle = Lifecycle()
    lifecycle.reserve()
    lifecycle.queued(3, SCENARIO, SIMULATED, Pace.FAST)
    ending = lifecycle.refused(3, "the rig was busy")
    lifecycle.release()
    assert (ending.status, ending.error, ending.metrics) == (
        RunStatus.FAILED, "the rig was busy", None)
    assert lifecycle.live is None
    lifecycle.reserve()  # free again


# -- what the loop reports ----------------------------------------------------------------


def test_started_runs_and_a_second_start_message_is_refused() -> None:
    lifecycle = Lifecycle()
    started(lifecycle, 1)
    assert lifecycle.live is not None and lifecycle.live.status is RunStatus.RUNNING
    with pytest.raises(TransitionRefused, match="a running run cannot become running"):
        lifecycle.started(1)
    assert lifecycle.started(2) is None  # not the live run: nothing changes


@pytest.mark.parametrize("reported", ["finished", "stopped", "estopped", "failed"])
def test_the_loops_end_is_kept(reported: str) -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    metrics = {"rms_acc_s": 0.5}
    ending = lifecycle.ended(1, reported, None, metrics, None)
    assert (ending.run_id, ending.status, ending.error, ending.metrics) == (
        1, RunStatus(reported), None, metrics)
    assert lifecycle.live is None


@pytest.mark.parametrize("reported", ["estopped", "tripped"])
def test_a_limit_trip_is_tripped_also_when_the_loop_calls_it_estopped(reported: str) -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    ending = lifecycle.ended(1, reported, None, {"n": 1.0}, TRIP)
    assert (ending.status, ending.metrics) == (RunStatus.TRIPPED, {"n": 1.0})


def test_the_storage_trip_makes_the_end_failed_without_metrics() -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    assert lifecycle.storage_tripped(1, "storage: disk full")
    assert not lifecycle.storage_tripped(1, "storage: again")  # once per run
    ending = lifecycle.ended(1, "estopped", "the link dropped", {"n": 1.0}, None)
    assert (ending.status, ending.error, ending.metrics) == (
        RunStatus.FAILED, "storage: disk full; the run was stopped (the link dropped)", None)


def test_the_storage_trip_needs_a_running_run() -> None:
    lifecycle = Lifecycle()
    assert not lifecycle.storage_tripped(1, "storage: disk full")
    lifecycle.reserve()
    lifecycle.queued(1, SCENARIO, SIMULATED, Pace.FAST)
    assert not lifecycle.storage_tripped(1, "storage: disk full")  # queued: nothing drives


def test_stopped_while_the_server_stops_is_interrupted_with_its_metrics() -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    lifecycle.server_stopping()
    ending = lifecycle.ended(1, "stopped", None, {"n": 2.0}, None)
    assert (ending.status, ending.error, ending.metrics) == (
        RunStatus.INTERRUPTED, INTERRUPTED, {"n": 2.0})


def test_a_finished_run_is_finished_while_the_server_stops() -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    lifecycle.server_stopping()
    assert lifecycle.ended(1, "finished", None, None, None).status is RunStatus.FINISHED


def test_the_loop_dying_ends_the_run_failed_with_its_reason() -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    ending = lifecycle.ended(1, "failed", "the loop process died (SIGKILL)", None, None)
    assert (ending.status, ending.error) == (RunStatus.FAILED,
                                            "the loop process died (SIGKILL)")


@pytest.mark.parametrize("reported", ["finished", "tripped"])
def test_a_queued_run_cannot_finish_or_trip_it_fails_saying_so(reported: str) -> None:
    lifecycle = Lifecycle()
    lifecycle.reserve()
    lifecycle.queued(1, SCENARIO, SIMULATED, Pace.FAST)
    ending = lifecycle.ended(1, reported, "why", {"n": 1.0}, TRIP)
    assert ending.status is RunStatus.FAILED and ending.metrics is None
    assert ending.error == f"the loop ended a queued run as {reported} (why)"


@pytest.mark.parametrize("reported", ["stopped", "estopped", "failed"])
def test_a_queued_run_may_end_without_starting(reported: str) -> None:
    lifecycle = Lifecycle()
    lifecycle.reserve()
    lifecycle.queued(1, SCENARIO, SIMULATED, Pace.FAST)
    assert lifecycle.ended(1, reported, None, None, None).status is RunStatus(reported)


def test_an_unknown_status_is_failed_naming_it() -> None:
    status, error, metrics = decide_end(RunStatus.RUNNING, "exploded", None, {"n": 1.0},
                                        None, storage_trip=None, server_stopping=False)
    assert (status, error, metrics) == (
        RunStatus.FAILED, "the loop ended the run with an unknown status 'exploded'", None)


def test_a_reported_live_status_is_refused_as_an_end() -> None:
    status, error, _ = decide_end(RunStatus.RUNNING, "running", None, None, None,
                                  storage_trip=None, server_stopping=False)
    assert (status, error) == (RunStatus.FAILED, "the loop ended a running run as running")


def test_the_end_of_a_run_that_no_longer_holds_the_rig_is_still_decided() -> None:
    lifecycle = Lifecycle()
    ending = lifecycle.ended(9, "estopped", None, None, TRIP)
    assert (ending.run_id, ending.status) == (9, RunStatus.TRIPPED)


def test_link_delay_is_kept_for_the_live_run_only() -> None:
    lifecycle = Lifecycle()
    started(lifecycle)
    lifecycle.link_delay(2, 5)
    assert lifecycle.live is not None and lifecycle.live.delay_ticks is None
    lifecycle.link_delay(1, 3)
    assert lifecycle.live is not None and lifecycle.live.delay_ticks == 3


def test_the_stream_codec_lists_the_run_statuses_in_their_order() -> None:
    from wire import qcs1  # the codec is shared with the agent, so it keeps its own tuple

    assert tuple(RunStatus) == qcs1.RUN_STATUSES
