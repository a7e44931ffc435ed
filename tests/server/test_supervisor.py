"""server/supervisor.py: the restart backoff on a fake clock, and a real loop process that is
killed (SIGKILL) and replaced: its run fails with the signal, the e-stop pressed while no
process runs is not inherited, and the next run on the new process finishes."""

from __future__ import annotations

import os
import signal

import pytest
from waiting import wait_until

from server.loopmessages import Message, RunEnded, RunStarted
from server.supervisor import RestartBackoff, Supervisor
from server.worker import LoopWorker
from sim.params import RigConfig
from sim.presets import preset
from sim.scenario import scenario_from_mapping


def test_the_first_death_restarts_at_once_then_the_delay_doubles_to_its_cap() -> None:
    b = RestartBackoff(first_backoff_s=1.0, max_backoff_s=8.0, stable_s=60.0)
    b.started(0.0)
    assert not b.due(0.0)
    now, delays = 10.0, []
    for _ in range(7):
        due = b.died(now)
        delays.append(due - now)
        assert not b.due(due - 1e-6)
        assert b.due(due)
        b.started(due)
        now = due + 1.0  # it dies again one second after each restart
    assert delays == [0.0, 1.0, 2.0, 4.0, 8.0, 8.0, 8.0]
    assert b.restarts == 7
    assert b.deaths_in_a_row == 7


def test_a_process_that_ran_stable_s_counts_as_a_first_death_again() -> None:
    b = RestartBackoff(first_backoff_s=1.0, max_backoff_s=30.0, stable_s=60.0)
    b.started(0.0)
    b.died(1.0)
    b.started(1.0)
    assert b.died(2.0) == 3.0  # second death in a row: 1 s
    b.started(3.0)
    assert b.died(3.0 + 59.9) == pytest.approx(3.0 + 59.9 + 2.0)  # third, not yet stable
    b.started(70.0)
    assert b.died(130.0) == 130.0  # ran 60 s: first death again, at once
    assert b.deaths_in_a_row == 1


def test_a_failed_restart_counts_as_a_death() -> None:
    b = RestartBackoff(first_backoff_s=2.0, max_backoff_s=30.0, stable_s=60.0)
    b.started(0.0)
    assert b.died(5.0) == 5.0
    assert b.died(5.5) == 7.5  # the restart at 5.0 did not come up: 2 s
    assert b.died(7.6) == 11.6
    assert b.restarts == 0
    b.started(11.6)
    assert b.restarts == 1
    assert not b.due(1e9)


@pytest.mark.parametrize("args", [(0.0, 1.0, 1.0), (2.0, 1.0, 1.0), (1.0, 2.0, 0.0)])
def test_bad_backoff_arguments_are_refused(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="must be > 0"):
        RestartBackoff(*args)


def _until_end(worker: LoopWorker, run_id: int, timeout_s: float) -> list[Message]:
    messages: list[Message] = []

    def ended() -> bool:
        messages.extend(worker.poll(timeout_s=0.05))
        return any(isinstance(m, RunEnded) and m.run_id == run_id for m in messages)

    wait_until(ended, f"run {run_id} ends", timeout_s, poll_s=0.0)
    return messages


@pytest.mark.slow
@pytest.mark.parametrize("spare", [True, False], ids=["spare", "no-spare"])
def test_a_killed_loop_process_fails_its_run_and_is_replaced(spare: bool) -> None:
    with LoopWorker(RigConfig(), realtime_priority=False) as worker:
        supervisor = Supervisor(worker, RestartBackoff(), spare=spare, interval_s=0.05)
        supervisor.start()
        try:
            first_pid = worker.pid
            assert first_pid is not None
            if spare:
                wait_until(lambda: worker.has_spare, "a spare is launched", 10.0)
                spare_pid = worker.spare_pid
                assert spare_pid is not None
                # it warms up on idle CPU time only
                assert os.sched_getscheduler(spare_pid) == os.SCHED_IDLE
            long_run = scenario_from_mapping(dict(preset("bump-passive"), duration_s=30.0))
            worker.start_run(1, long_run, "realtime")
            messages: list[Message] = []
            while not any(isinstance(m, RunStarted) for m in messages):
                messages += worker.poll(timeout_s=0.05)
            os.kill(first_pid, signal.SIGKILL)
            worker.estop()  # pressed while no loop process runs: harmless
            ended = [m for m in _until_end(worker, 1, 30.0) if isinstance(m, RunEnded)]
            assert ended[0].status == "failed"
            assert ended[0].error == ("the loop process died during the run (killed by "
                                      "signal SIGKILL)")
            wait_until(lambda: supervisor.problem is None and worker.alive,
                       "the loop process is replaced", 120.0)
            assert worker.pid not in (None, first_pid)
            assert supervisor.restarts == 1
            if spare:
                assert worker.pid == spare_pid  # the old spare took over, normal policy
                assert os.sched_getscheduler(spare_pid) == os.SCHED_OTHER
                # and a new spare is launched right after
                wait_until(lambda: worker.has_spare, "a new spare after the restart", 120.0)
                assert worker.spare_pid != spare_pid
            else:
                assert not worker.has_spare
            # the new process inherits no stale press: the next run finishes
            short_run = scenario_from_mapping(dict(preset("bump-passive"), duration_s=1.0))
            worker.start_run(2, short_run, "fast")
            end = [m for m in _until_end(worker, 2, 30.0) if isinstance(m, RunEnded)][-1]
            assert (end.status, end.error) == ("finished", None)
        finally:
            supervisor.stop()
            supervisor.join(timeout=10)
